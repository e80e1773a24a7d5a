"""drope_traj.nn."""
