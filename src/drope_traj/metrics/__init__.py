"""drope_traj.metrics."""
