"""drope_traj.sumo."""
