"""drope_traj.nn: rotary maths, attention variants and the DRoPE-Traj network.

Dimension glossary used in every shape comment (``# [B, H, N, D]``):

* ``B``: scenes in the batch (or scene x agent rows for per-agent temporal attention);
* ``A``: agents per scene;
* ``T``: time steps (2 Hz tokens);
* ``N``: tokens in one attention call (``Nq`` queries, ``Nk`` keys);
* ``H``: attention heads;
* ``D``: width of one head (``C // H``); ``P = D // 2`` rotation pairs;
* ``C``: token channels;
* ``K``: neighbours per query (kNN RPE).

A pose is ``(x, y, heading)`` in metres and radians, shape ``[..., 3]``.
"""
