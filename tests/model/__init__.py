"""Tests of drope_traj.model."""
