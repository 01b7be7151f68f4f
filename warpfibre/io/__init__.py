"""What a run leaves: the run folder, time series, snapshots + XDMF, checkpoints, pictures."""
