"""The step: the fluid, the immersed boundary, the particles (joints, contacts), turbulence, and the Simulation that
runs them in the order of its StepPlan, with an Execution saying how."""
