"""Attention variants of DRoPE-Traj behind one interface (``PoseAttention``); see style.md §4."""

from drope_traj.nn.attention.base import KeyValues, PoseAttention
from drope_traj.nn.attention.head_by_head import HeadByHeadAttention
from drope_traj.nn.attention.intra_head import IntraHeadAttention
from drope_traj.nn.attention.plain import PlainAttention
from drope_traj.nn.attention.rope_only import RoPEOnlyAttention
from drope_traj.nn.attention.rotary_attention import RotaryAttention
from drope_traj.nn.attention.rpe import RPEAttention
from drope_traj.nn.attention.scene_centric import SceneCentricAttention

__all__ = [
    "HeadByHeadAttention",
    "IntraHeadAttention",
    "KeyValues",
    "PlainAttention",
    "PoseAttention",
    "RPEAttention",
    "RoPEOnlyAttention",
    "RotaryAttention",
    "SceneCentricAttention",
]
