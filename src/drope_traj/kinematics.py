"""Kinematic control space shared by preprocessing (labels) and the model (rollout).

The action space follows KiGRAS (Zhao et al., 2024, "KiGRAS: Kinematic-Driven Generative Model
for Realistic Agent Simulation"): an agent's motion over one 0.5 s step is described by a constant
longitudinal acceleration and a constant yaw rate, each drawn from a fixed set of bins, and the
product of the two sets is the token vocabulary of the policy head.

State convention: ``state[..., :] = (x, y, heading, speed)`` with heading in rad (CCW from +x)
and speed signed along the heading (m/s). The motion model is a unicycle: heading changes by
``yaw_rate * dt`` whatever the speed, so every type can turn in place (pedestrians do; for
vehicles the labels of a parked car simply carry yaw rate ~0). Over one 2 Hz step the model is
integrated exactly on the 10 Hz grid (five 0.1 s sub-steps, midpoint rule per sub-step), so
``ActionSpace.step`` equals every fifth state of ``ActionSpace.upsample`` by construction and the
10 Hz trajectory handed to WOSAC is the same motion the policy was trained on. The forward model
is the space's methods (``integrate`` controls, ``step`` / ``upsample`` / ``replay`` action
labels): the space owns ``dt``, the sub-steps and the per-type speed bounds they need.

Per-type settings (``TypeDynamics``) scale the shared bins (pedestrians: gentler acceleration,
faster turning) and bound the speed (pedestrians and cyclists do not reverse).

Inverse kinematics (``infer_actions``) is closed loop: the label at step ``t`` is the action
that, applied to the state *reconstructed so far*, lands closest to the logged state at
``t + 1``. Quantisation error therefore stays bounded instead of accumulating.

Shapes: ``...`` any batch shape (e.g. ``[B, A]``), T 2 Hz steps, S action steps, K actions.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from typing import NamedTuple

import torch

from drope_traj.core.geometry import wrap_angle
from drope_traj.core.layout import TOKEN_DT, TOKEN_STRIDE

#: The labeller's cost weights, one home for every default (preprocessing's ``SceneConfig``,
#: recovery and closed-loop relabelling, ``conf/preprocess.yaml``): ``|dp|^2 + w_h dh^2 +
#: w_v dv^2`` in m^2, with w_h in m^2/rad^2 and w_v in m^2/(m/s)^2. At w_h = 1 the one-step
#: labeller mends centimetres of position with yaw-rate swings (lag-1 autocorrelation of the
#: yaw residual -0.54 on generated and real scenes, a limit cycle it never leaves); at 10 it is
#: -0.11 / -0.05 for 0.035 / 0.080 m replay error at 8 s (results/kinematics.md, "Tokens").
DEFAULT_HEADING_WEIGHT = 10.0
DEFAULT_SPEED_WEIGHT = 0.01


@dataclass(frozen=True)
class TypeDynamics:
    """Per-object-type scaling of the shared bins and speed bounds.

    Attributes:
        accel_scale: multiplies ``ActionSpace.accel_bins`` for this type.
        yaw_rate_scale: multiplies ``ActionSpace.yaw_rate_bins`` for this type.
        min_speed: lower speed bound in m/s (``-inf``: may reverse without limit).
        max_speed: upper speed bound in m/s.
    """

    accel_scale: float = 1.0
    yaw_rate_scale: float = 1.0
    min_speed: float = -math.inf
    max_speed: float = math.inf

    def __post_init__(self) -> None:
        if self.accel_scale <= 0 or self.yaw_rate_scale <= 0:
            raise ValueError(f"TypeDynamics scales must be > 0, got {self}")
        if not self.min_speed < self.max_speed:
            raise ValueError(f"TypeDynamics needs min_speed < max_speed, got {self}")


#: Defaults of ``ActionSpace.from_grid`` (justified in results/kinematics.md): vehicles may
#: reverse; pedestrians accelerate gently, turn fast and never walk backwards; cyclists never
#: ride backwards.
DEFAULT_VEHICLE = TypeDynamics()
DEFAULT_PEDESTRIAN = TypeDynamics(accel_scale=0.5, yaw_rate_scale=3.0, min_speed=0.0)
DEFAULT_CYCLIST = TypeDynamics(min_speed=0.0)


def _as_dynamics(value: TypeDynamics | Mapping) -> TypeDynamics:
    if isinstance(value, TypeDynamics):
        return value
    return TypeDynamics(**{k: float(v) for k, v in dict(value).items()})


def power_bins(num: int, max_abs: float, power: float) -> tuple[float, ...]:
    """Symmetric bins ``max_abs * sign(u) * |u| ** power`` for ``u`` uniform in [-1, 1].

    ``power > 1`` packs bins near zero, where most logged actions are, and keeps the range;
    ``num`` odd guarantees an exact zero bin (constant speed / straight ahead).
    """
    if num < 2 or max_abs <= 0 or power <= 0:
        raise ValueError(
            f"power_bins needs num >= 2, max_abs > 0, power > 0; got {num}, {max_abs}, {power}"
        )
    half = (num - 1) / 2.0
    u = (torch.arange(num, dtype=torch.float64) - half) / half  # exact 0 for odd num
    return tuple(float(v) for v in max_abs * torch.sign(u) * u.abs() ** power)


@dataclass(frozen=True)
class ActionSpace:
    """Discrete (acceleration, yaw rate) vocabulary: ``num_actions = len(accel) * len(yaw)``.

    Action ``k`` means accel bin ``k // num_yaw_rates`` and yaw-rate bin ``k % num_yaw_rates``,
    each multiplied by the agent type's scale.

    Attributes:
        accel_bins: base accelerations, m/s^2 (vehicles use them as they are by default).
        yaw_rate_bins: base yaw rates, rad/s.
        vehicle, pedestrian, cyclist: per-type dynamics; ``unset``/``other`` use ``vehicle``.
        dt: seconds per action step (2 Hz policy: 0.5).
        substeps: integration sub-steps per action step (5 gives WOMD's 10 Hz grid).
    """

    accel_bins: tuple[float, ...]
    yaw_rate_bins: tuple[float, ...]
    vehicle: TypeDynamics = field(default_factory=TypeDynamics)
    pedestrian: TypeDynamics = field(default_factory=TypeDynamics)
    cyclist: TypeDynamics = field(default_factory=TypeDynamics)
    dt: float = TOKEN_DT
    substeps: int = TOKEN_STRIDE

    def __post_init__(self) -> None:
        # Hydra hands over ListConfig / DictConfig; freeze them into tuples / dataclasses.
        object.__setattr__(self, "accel_bins", tuple(float(v) for v in self.accel_bins))
        object.__setattr__(self, "yaw_rate_bins", tuple(float(v) for v in self.yaw_rate_bins))
        for name in ("vehicle", "pedestrian", "cyclist"):
            object.__setattr__(self, name, _as_dynamics(getattr(self, name)))
        for name in ("accel_bins", "yaw_rate_bins"):
            bins = getattr(self, name)
            if len(bins) < 1 or any(b >= c for b, c in zip(bins, bins[1:], strict=False)):
                raise ValueError(f"ActionSpace.{name} must be non-empty and increasing, got {bins}")
        if self.dt <= 0 or self.substeps < 1:
            raise ValueError(
                f"ActionSpace needs dt > 0 and substeps >= 1, got {self.dt}, {self.substeps}"
            )

    @classmethod
    def from_grid(
        cls,
        num_accel: int = 33,
        max_accel: float = 6.0,
        accel_power: float = 2.0,
        num_yaw_rate: int = 33,
        max_yaw_rate: float = 1.0,
        yaw_rate_power: float = 2.0,
        vehicle: TypeDynamics | Mapping | None = None,
        pedestrian: TypeDynamics | Mapping | None = None,
        cyclist: TypeDynamics | Mapping | None = None,
        dt: float = TOKEN_DT,
        substeps: int = TOKEN_STRIDE,
    ) -> ActionSpace:
        """Build the bins with ``power_bins`` (the form the configs use)."""
        return cls(
            accel_bins=power_bins(num_accel, max_accel, accel_power),
            yaw_rate_bins=power_bins(num_yaw_rate, max_yaw_rate, yaw_rate_power),
            vehicle=_as_dynamics(vehicle if vehicle is not None else DEFAULT_VEHICLE),
            pedestrian=_as_dynamics(pedestrian if pedestrian is not None else DEFAULT_PEDESTRIAN),
            cyclist=_as_dynamics(cyclist if cyclist is not None else DEFAULT_CYCLIST),
            dt=dt,
            substeps=substeps,
        )

    # --- sizes ------------------------------------------------------------------------------
    @property
    def num_accels(self) -> int:
        return len(self.accel_bins)

    @property
    def num_yaw_rates(self) -> int:
        return len(self.yaw_rate_bins)

    @property
    def num_actions(self) -> int:
        return self.num_accels * self.num_yaw_rates

    # --- per-type tables --------------------------------------------------------------------
    def type_dynamics(self) -> tuple[TypeDynamics, ...]:
        """Dynamics indexed by ``ObjectType`` value (0 unset .. 4 other)."""
        return (self.vehicle, self.vehicle, self.pedestrian, self.cyclist, self.vehicle)

    def _type_table(self, attr: str, agent_type: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
        table = torch.tensor(
            [getattr(d, attr) for d in self.type_dynamics()], dtype=like.dtype, device=like.device
        )
        return table[agent_type.clamp(0, len(table) - 1)]

    def speed_bounds(
        self, agent_type: torch.Tensor | None, like: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(min, max) speed per agent, shaped like ``agent_type`` (scalars when it is None)."""
        if agent_type is None:
            vehicle = self.vehicle
            return (
                torch.tensor(vehicle.min_speed, dtype=like.dtype, device=like.device),
                torch.tensor(vehicle.max_speed, dtype=like.dtype, device=like.device),
            )
        return (
            self._type_table("min_speed", agent_type, like),
            self._type_table("max_speed", agent_type, like),
        )

    def decode(
        self, idx: torch.Tensor, agent_type: torch.Tensor, dtype: torch.dtype = torch.float32
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Action indices -> (acceleration m/s^2, yaw rate rad/s).

        Args:
            idx: ``[...]`` int64 in ``[0, num_actions)``; negative (masked) entries decode to 0.
            agent_type: ObjectType, broadcastable to ``idx``.
            dtype: floating dtype of the outputs.

        Returns:
            ``(accel [...], yaw_rate [...])``.
        """
        ref = torch.empty((), dtype=dtype, device=idx.device)
        accel_bins = torch.tensor(self.accel_bins, dtype=dtype, device=idx.device)
        yaw_bins = torch.tensor(self.yaw_rate_bins, dtype=dtype, device=idx.device)
        safe = idx.clamp(min=0)
        accel = accel_bins[safe // self.num_yaw_rates] * self._type_table(
            "accel_scale", agent_type, ref
        )
        yaw_rate = yaw_bins[safe % self.num_yaw_rates] * self._type_table(
            "yaw_rate_scale", agent_type, ref
        )
        masked = idx < 0
        return accel.masked_fill(masked, 0.0), yaw_rate.masked_fill(masked, 0.0)

    def all_actions(
        self, agent_type: torch.Tensor, dtype: torch.dtype = torch.float32
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Every action for every agent: ``(accel [..., K], yaw_rate [..., K])``."""
        idx = torch.arange(self.num_actions, device=agent_type.device)
        return self.decode(idx, agent_type[..., None], dtype=dtype)

    # --- forward model ----------------------------------------------------------------------
    def integrate(
        self,
        state0: torch.Tensor,
        accel: torch.Tensor,
        yaw_rate: torch.Tensor,
        agent_type: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Sub-step states of controls held constant over each action step.

        Args:
            state0: ``[..., 4]`` state at the start (e.g. the current step).
            accel: ``[..., S]`` m/s^2, one per action step.
            yaw_rate: ``[..., S]`` rad/s.
            agent_type: ``[...]`` ObjectType selecting the speed bounds (None: the vehicle's).

        Returns:
            ``[..., substeps * S, 4]``: the states ``dt / substeps``, ``2 dt / substeps``, ...
            after ``state0`` (itself excluded), heading wrapped to [-pi, pi); with the defaults
            16 actions give WOSAC's 80 future 10 Hz steps.
        """
        v_min, v_max = self.speed_bounds(agent_type, state0[..., 0])
        h = self.dt / self.substeps
        return torch.stack(
            list(_integrate(state0, accel, yaw_rate, h, self.substeps, v_min, v_max)), dim=-2
        )

    def step(
        self, state: torch.Tensor, action: torch.Tensor, agent_type: torch.Tensor
    ) -> torch.Tensor:
        """The state one action step later: ``state [..., 4]``, ``action [...]`` -> ``[..., 4]``.

        Equal to every ``substeps``-th state of :meth:`upsample` by construction (the same
        sub-steps), so a closed-loop rollout moves exactly as its 10 Hz trajectory.
        """
        accel, yaw_rate = self.decode(action, agent_type, dtype=state.dtype)
        v_min, v_max = self.speed_bounds(agent_type, state[..., 0])
        h = self.dt / self.substeps
        *_, last = _integrate(
            state, accel[..., None], yaw_rate[..., None], h, self.substeps, v_min, v_max
        )
        return last

    def upsample(
        self, state0: torch.Tensor, action: torch.Tensor, agent_type: torch.Tensor
    ) -> torch.Tensor:
        """Sub-step (10 Hz) states of action labels: ``state0 [..., 4]``, ``action [..., S]`` ->
        ``[..., substeps * S, 4]`` (see :meth:`integrate`); masked labels (-1) hold speed and
        heading."""
        accel, yaw_rate = self.decode(action, agent_type[..., None], dtype=state0.dtype)
        return self.integrate(state0, accel, yaw_rate, agent_type)

    def replay(
        self, state0: torch.Tensor, action: torch.Tensor, agent_type: torch.Tensor
    ) -> torch.Tensor:
        """Action-step (2 Hz) states of action labels: ``state0 [..., 4]``, ``action [..., S]`` ->
        ``[..., S, 4]``, the end of every step of :meth:`upsample`."""
        return self.upsample(state0, action, agent_type)[..., self.substeps - 1 :: self.substeps, :]


def _substep(
    state: torch.Tensor,
    accel: torch.Tensor,
    yaw_rate: torch.Tensor,
    h: float,
    v_min: torch.Tensor,
    v_max: torch.Tensor,
) -> torch.Tensor:
    """One sub-step of ``h`` seconds: speed and heading linear in time.

    The displacement is the chord of the arc at the mean speed, ``v_mid * h * sinc(w h / 2)``
    along the mid-step heading, which is exact for constant speed (circle) and for constant
    heading (straight line with constant acceleration).
    """
    x, y, heading, speed = state.unbind(-1)
    new_speed = torch.minimum(torch.maximum(speed + accel * h, v_min), v_max)
    new_heading = heading + yaw_rate * h
    mid_speed = 0.5 * (speed + new_speed)
    mid_heading = heading + 0.5 * yaw_rate * h
    chord = mid_speed * h * torch.sinc(yaw_rate * h / (2.0 * math.pi))
    x = x + chord * torch.cos(mid_heading)
    y = y + chord * torch.sin(mid_heading)
    return torch.stack((x, y, wrap_angle(new_heading), new_speed), dim=-1)


def _integrate(
    state: torch.Tensor,
    accel: torch.Tensor,
    yaw_rate: torch.Tensor,
    h: float,
    substeps: int,
    v_min: torch.Tensor,
    v_max: torch.Tensor,
) -> Iterator[torch.Tensor]:
    """The one integrator: every sub-step state, each control ``[..., S]`` held for ``substeps``."""
    for s in range(accel.shape[-1]):
        for _ in range(substeps):
            state = _substep(state, accel[..., s], yaw_rate[..., s], h, v_min, v_max)
            yield state


def speed_along_heading(vx: torch.Tensor, vy: torch.Tensor, heading: torch.Tensor) -> torch.Tensor:
    """Signed speed: world velocity projected on the heading direction."""
    return vx * torch.cos(heading) + vy * torch.sin(heading)


class InferredActions(NamedTuple):
    """Result of ``infer_actions``.

    Attributes:
        action: ``[..., T]`` int64, action from step t to t + 1; -1 where t or t + 1 is invalid
            (so the last step is always -1).
        state: ``[..., T, 4]`` the closed-loop reconstruction (log state where a chain starts or
            is reset; zeros where invalid).
    """

    action: torch.Tensor
    state: torch.Tensor


def _candidate_costs(
    state: torch.Tensor,
    target: torch.Tensor,
    accel: torch.Tensor,
    yaw_rate: torch.Tensor,
    v_min: torch.Tensor,
    v_max: torch.Tensor,
    space: ActionSpace,
    heading_weight: float,
    speed_weight: float,
) -> torch.Tensor:
    """Cost of every (accel, yaw-rate) pair from ``state`` against ``target``: ``[..., Na, Nw]``.

    The same sub-step arithmetic as ``ActionSpace.step``, factorised: within a step the speed
    depends only on the acceleration and the heading only on the yaw rate, so each sub-step's
    displacement is ``mid_speed[a] * chord_dir[w]`` and the end position of all ``Na x Nw``
    candidates is one batched matrix product over the sub-steps instead of ``Na x Nw`` separate
    integrations with trigonometry.
    """
    h = space.dt / space.substeps
    x0, y0, heading0, speed0 = state.unbind(-1)  # [...]
    speeds = [speed0[..., None].expand(accel.shape)]
    for _ in range(space.substeps):
        nxt = speeds[-1] + accel * h
        speeds.append(torch.minimum(torch.maximum(nxt, v_min[..., None]), v_max[..., None]))
    speed = torch.stack(speeds, dim=-1)  # [..., Na, S + 1]
    mid_speed = 0.5 * (speed[..., 1:] + speed[..., :-1])  # [..., Na, S]
    j = torch.arange(space.substeps, dtype=state.dtype, device=state.device) + 0.5  # [S]
    mid_heading = heading0[..., None, None] + yaw_rate[..., None] * (j * h)  # [..., Nw, S]
    chord = h * torch.sinc(yaw_rate * h / (2.0 * math.pi))[..., None]  # [..., Nw, 1]
    dx = mid_speed @ (chord * torch.cos(mid_heading)).transpose(-1, -2)  # [..., Na, Nw]
    dy = mid_speed @ (chord * torch.sin(mid_heading)).transpose(-1, -2)
    tx, ty, th, tv = target.unbind(-1)
    cost = (x0[..., None, None] + dx - tx[..., None, None]) ** 2 + (
        y0[..., None, None] + dy - ty[..., None, None]
    ) ** 2
    d_heading = wrap_angle(heading0[..., None] + yaw_rate * space.dt - th[..., None])  # [..., Nw]
    d_speed = speed[..., -1] - tv[..., None]  # [..., Na]
    return (
        cost
        + heading_weight * d_heading[..., None, :] ** 2
        + speed_weight * d_speed[..., :, None] ** 2
    )


def _per_type_bins(
    agent_type: torch.Tensor, space: ActionSpace, like: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Each agent's scaled bins and speed bounds.

    Returns ``accel [..., Na]``, ``yaw [..., Nw]``, ``v_min, v_max [...]``.
    """
    ref = torch.empty((), dtype=like.dtype, device=like.device)
    accel = (
        torch.tensor(space.accel_bins, dtype=like.dtype, device=like.device)
        * space._type_table("accel_scale", agent_type, ref)[..., None]
    )  # [..., Na]
    yaw_rate = (
        torch.tensor(space.yaw_rate_bins, dtype=like.dtype, device=like.device)
        * space._type_table("yaw_rate_scale", agent_type, ref)[..., None]
    )  # [..., Nw]
    v_min, v_max = space.speed_bounds(agent_type, ref)
    return accel, yaw_rate, v_min, v_max


def action_costs(
    state: torch.Tensor,
    target: torch.Tensor,
    agent_type: torch.Tensor,
    space: ActionSpace,
    heading_weight: float = DEFAULT_HEADING_WEIGHT,
    speed_weight: float = DEFAULT_SPEED_WEIGHT,
) -> torch.Tensor:
    """Cost of every action from ``state [..., 4]`` towards ``target [..., 4]``: ``[..., V]``.

    The cost ``infer_actions`` labels with (``|dp|^2 + heading_weight * wrap(dh)^2 +
    speed_weight * dv^2``), indexed like the actions (``a * num_yaw_rates + w``), so that its
    argmin is the label a state would get towards the logged next state — what closed-loop
    training (``drope_traj.model.closed_loop``) recomputes from simulated states.
    """
    accel, yaw_rate, v_min, v_max = _per_type_bins(agent_type, space, state)
    cost = _candidate_costs(
        state, target, accel, yaw_rate, v_min, v_max, space, heading_weight, speed_weight
    )
    return cost.flatten(-2)  # [..., Na * Nw]


def infer_actions(
    pos: torch.Tensor,
    heading: torch.Tensor,
    speed: torch.Tensor,
    valid: torch.Tensor,
    agent_type: torch.Tensor,
    space: ActionSpace,
    reset: torch.Tensor | None = None,
    heading_weight: float = DEFAULT_HEADING_WEIGHT,
    speed_weight: float = DEFAULT_SPEED_WEIGHT,
) -> InferredActions:
    """Closed-loop action labels from logged 2 Hz states.

    At each step every action is applied to the reconstructed state and the one whose result is
    nearest to the logged next state wins, with the cost
    ``|dp|^2 + heading_weight * wrap(dh)^2 + speed_weight * dv^2`` (m^2, rad^2, (m/s)^2).
    A chain starts at the log state of every step whose predecessor is invalid (first
    appearance, after a gap) and wherever ``reset`` is set (e.g. the current step, so that a
    rollout from the logged current state replays the future labels exactly). A transition gets
    a label only when both ends are valid; nothing is invented for missing steps.

    Args:
        pos: ``[..., T, 2]`` logged positions.
        heading: ``[..., T]`` logged headings (any wrapping).
        speed: ``[..., T]`` logged signed speed (see ``speed_along_heading``).
        valid: ``[..., T]`` bool.
        agent_type: ``[...]`` ObjectType.
        space: the action space.
        reset: ``[..., T]`` or ``[T]`` bool, steps where the reconstruction restarts from the log.
        heading_weight: weight of the squared heading error, m^2 / rad^2.
        speed_weight: weight of the squared speed error, m^2 / (m/s)^2.

    Returns:
        ``InferredActions(action [..., T], state [..., T, 4])``.
    """
    num_steps = pos.shape[-2]
    valid = valid.bool()
    log = torch.cat((pos, wrap_angle(heading)[..., None], speed[..., None]), dim=-1)  # [..., T, 4]
    log = torch.where(valid[..., None], log, torch.zeros_like(log))  # invalid steps may hold NaN
    if reset is None:
        reset = torch.zeros_like(valid)
    reset = reset.bool().expand_as(valid)
    accel_a, yaw_w, v_min, v_max = _per_type_bins(agent_type, space, pos)

    actions = torch.full(valid.shape, -1, dtype=torch.long, device=pos.device)  # [..., T]
    states = torch.zeros_like(log)  # [..., T, 4]
    state = log[..., 0, :]
    for t in range(num_steps):
        fresh = reset[..., t] | ~valid[..., t - 1] if t > 0 else torch.ones_like(valid[..., 0])
        state = torch.where(fresh[..., None], log[..., t, :], state)  # [..., 4]
        state = torch.where(valid[..., t, None], state, torch.zeros_like(state))
        states[..., t, :] = state
        if t == num_steps - 1:
            break
        target = log[..., t + 1, :]  # [..., 4]
        cost = _candidate_costs(
            state, target, accel_a, yaw_w, v_min, v_max, space, heading_weight, speed_weight
        )
        best = cost.flatten(-2).argmin(-1)  # [...], index a * Nw + w
        labelled = valid[..., t] & valid[..., t + 1]
        actions[..., t] = torch.where(labelled, best, torch.full_like(best, -1))
        state = space.step(state, best, agent_type)
    return InferredActions(action=actions, state=states)


__all__ = [
    "DEFAULT_HEADING_WEIGHT",
    "DEFAULT_SPEED_WEIGHT",
    "ActionSpace",
    "InferredActions",
    "TypeDynamics",
    "action_costs",
    "infer_actions",
    "power_bins",
    "speed_along_heading",
    "wrap_angle",
]
