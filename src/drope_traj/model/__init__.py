"""drope_traj.model."""
