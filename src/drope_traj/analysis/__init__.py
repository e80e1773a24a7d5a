"""drope_traj.analysis: the paper's statistics over results (sweeps, Table 2, power, paired
differences, the learning curve, collision kinds); the speed benchmarks are ``drope_traj.bench``.

Every module is a ``drope-bench`` suite (``add_arguments`` + ``run``, :mod:`drope_traj.bench.cli`)
and also runs as ``python -m drope_traj.analysis.<module>``.
"""
