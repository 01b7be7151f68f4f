"""What a user runs: the command line, single runs, sweeps, the stiffness study, benchmarks and validations."""
