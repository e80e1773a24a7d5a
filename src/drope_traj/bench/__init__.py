"""drope_traj.bench."""
