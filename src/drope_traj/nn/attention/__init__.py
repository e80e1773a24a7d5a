"""drope_traj.nn.attention."""
