"""drope_traj.data."""
