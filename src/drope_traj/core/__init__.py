"""Foundations every stage shares and that import nothing of the project.

Errors and exit codes, the 2 Hz token layout, atomic file I/O, the project's paths, the allocator
setting, progress lines, warning filters and plane geometry.
"""
