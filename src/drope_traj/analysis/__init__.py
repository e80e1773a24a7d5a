"""drope_traj.analysis: the paper's statistics over results (sweeps, Table 2, power, paired
differences, the learning curve, collision kinds); the speed benchmarks are ``drope_traj.bench``."""
