"""drope_traj.womd."""
