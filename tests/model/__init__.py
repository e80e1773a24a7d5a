"""Tests of drope_traj.model and the DRoPE-Traj network."""
