"""Typed settings of the SUMO scene generator, validated where they are built.

Every section of ``conf/generate.yaml`` is instantiated into one of these frozen dataclasses by
Hydra (``_target_``; the whole file by :func:`build_config`), so a typo or an impossible value
fails at start-up with a message that names the config key and the allowed values, instead of
deep inside a SUMO run.

Ranges are ``[low, high]`` pairs: each network draws its own value uniformly from the range,
which is how the dataset varies density, geometry and driving style between simulations.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

from drope_traj.core.errors import UsageError
from drope_traj.core.layout import WOMD_DT, WOMD_NUM_STEPS

if TYPE_CHECKING:
    from omegaconf import DictConfig

#: Network families understood by :mod:`drope_traj.sumo.network`.
FAMILIES = ("grid", "spider", "random")
#: Junction control types a node may be given (SUMO node ``type`` values).
JUNCTION_TYPES = ("traffic_light", "priority", "priority_stop", "allway_stop", "right_before_left")
#: Car departures / h / car-lane-km at which even all-signal nets gridlocked within minutes
#: (sumo-scenes.md §2.2, §3.3); denser demand cannot give the steady traffic scenes need.
MAX_CAR_DENSITY = 320.0


class ConfigError(UsageError, ValueError):
    """A generator setting is invalid; the message names the key and what is allowed."""


def _range(key: str, value: Sequence[float], low: float, high: float) -> tuple[float, float]:
    """Validate a ``[lo, hi]`` range that must lie inside ``[low, high]``."""
    vals = tuple(float(v) for v in value)
    if len(vals) != 2 or not (low <= vals[0] <= vals[1] <= high):
        raise ConfigError(
            f"{key}: expected [lo, hi] with {low} <= lo <= hi <= {high}, got {list(value)}"
        )
    return vals  # type: ignore[return-value]


def _positive(key: str, value: float, strict: bool = True) -> float:
    if value < 0 or (strict and value == 0):
        raise ConfigError(
            f"{key}: expected a {'positive' if strict else 'non-negative'} number, got {value}"
        )
    return float(value)


@dataclass(frozen=True)
class RoadClass:
    """One kind of two-way road; both directions of a road share it.

    Widths of 0 mean the road has no such lane. A parking strip is a kerb-side lane that no
    simulated class may use; it widens the drivable area and holds the parked cars.
    """

    lanes: int
    speed: float  # m/s
    priority: int
    lane_width: float
    sidewalk_width: float
    bike_lane_width: float
    parking_width: float
    weight: float


@dataclass(frozen=True)
class NetworkConfig:
    """How road networks are drawn (netgenerate + per-road / per-junction randomisation)."""

    families: Sequence[str]
    family_weights: Sequence[float]
    road_classes: Sequence[Mapping]
    junction_weights: Mapping[str, float]
    grid_junctions: Sequence[int]
    grid_block_m: Sequence[float]
    grid_attach_m: Sequence[float]
    spider_arms: Sequence[int]
    spider_circles: Sequence[int]
    spider_radius_m: Sequence[float]
    random_iterations: Sequence[int]
    random_min_distance_m: float
    random_max_distance_m: float
    max_car_lane_km: float
    signal_cycle_s: float

    def __post_init__(self) -> None:
        fams = tuple(self.families)
        bad = [f for f in fams if f not in FAMILIES]
        if not fams or bad:
            raise ConfigError(
                f"network.families: unknown family {bad or '(empty list)'}; "
                f"allowed values are {list(FAMILIES)}"
            )
        if (
            len(self.family_weights) != len(fams)
            or min(self.family_weights) < 0
            or sum(self.family_weights) <= 0
        ):
            raise ConfigError(
                f"network.family_weights: need {len(fams)} non-negative weights "
                f"(one per family in {list(fams)}), got {list(self.family_weights)}"
            )
        object.__setattr__(self, "families", fams)
        object.__setattr__(self, "family_weights", tuple(float(w) for w in self.family_weights))
        classes = tuple(
            c if isinstance(c, RoadClass) else RoadClass(**c) for c in self.road_classes
        )
        if not classes:
            raise ConfigError("network.road_classes: at least one road class is required")
        for i, c in enumerate(classes):
            if c.lanes < 1 or c.lanes > 4:
                raise ConfigError(f"network.road_classes[{i}].lanes: allowed 1..4, got {c.lanes}")
            _positive(f"network.road_classes[{i}].speed", c.speed)
            _positive(f"network.road_classes[{i}].lane_width", c.lane_width)
            _positive(f"network.road_classes[{i}].weight", c.weight, strict=False)
        object.__setattr__(self, "road_classes", classes)
        weights = dict(self.junction_weights)
        bad = [k for k in weights if k not in JUNCTION_TYPES]
        if bad or not weights or sum(weights.values()) <= 0 or min(weights.values()) < 0:
            raise ConfigError(
                f"network.junction_weights: keys must be among "
                f"{list(JUNCTION_TYPES)} with non-negative weights summing > 0, "
                f"got {weights}"
            )
        object.__setattr__(self, "junction_weights", weights)
        for key in ("grid_junctions", "spider_arms", "spider_circles", "random_iterations"):
            lo, hi = _range(f"network.{key}", getattr(self, key), 2, 200)
            object.__setattr__(self, key, (int(lo), int(hi)))
        for key in ("grid_block_m", "spider_radius_m"):
            object.__setattr__(self, key, _range(f"network.{key}", getattr(self, key), 30, 500))
        object.__setattr__(
            self, "grid_attach_m", _range("network.grid_attach_m", self.grid_attach_m, 0, 500)
        )
        _positive("network.max_car_lane_km", self.max_car_lane_km)


@dataclass(frozen=True)
class DemandConfig:
    """Traffic demand per simulation; every range is drawn once per network.

    Car density is in departures per hour per car-lane-km. The other classes are ratios of the
    car departures. Parked cars are placed on the parking strips of a share of the roads.
    """

    car_density: Sequence[float]
    random_family_density_scale: float
    truck_ratio: Sequence[float]
    bus_ratio: Sequence[float]
    motorcycle_ratio: Sequence[float]
    bicycle_ratio: Sequence[float]
    pedestrian_ratio: Sequence[float]
    parking_occupancy: Sequence[float]
    sigma: Sequence[float]
    lanechange_duration_s: Sequence[float]

    def __post_init__(self) -> None:
        object.__setattr__(
            self,
            "car_density",
            _range("demand.car_density", self.car_density, 1.0, MAX_CAR_DENSITY),
        )
        for key in ("truck_ratio", "bus_ratio", "motorcycle_ratio", "bicycle_ratio"):
            object.__setattr__(self, key, _range(f"demand.{key}", getattr(self, key), 0.0, 1.0))
        object.__setattr__(
            self,
            "pedestrian_ratio",
            _range("demand.pedestrian_ratio", self.pedestrian_ratio, 0.0, 5.0),
        )
        object.__setattr__(
            self,
            "parking_occupancy",
            _range("demand.parking_occupancy", self.parking_occupancy, 0.0, 1.0),
        )
        object.__setattr__(self, "sigma", _range("demand.sigma", self.sigma, 0.0, 1.0))
        object.__setattr__(
            self,
            "lanechange_duration_s",
            _range("demand.lanechange_duration_s", self.lanechange_duration_s, 0.5, 10.0),
        )
        if not 0 < self.random_family_density_scale <= 1:
            raise ConfigError(
                "demand.random_family_density_scale: allowed (0, 1], got "
                f"{self.random_family_density_scale}"
            )


@dataclass(frozen=True)
class WindowConfig:
    """How windows are cut from a simulation and turned into WOMD scenarios."""

    warmup_s: float
    window_stride_s: float
    sdc_separation_m: float
    max_sdcs_per_window: int
    radius_m: float
    map_half_size_m: float
    signal_radius_m: float
    max_tracks: int
    max_tracks_to_predict: int
    min_sdc_travel_m: float
    min_neighbours: int
    jam_mean_speed_mps: float
    jam_stopped_share: float

    def __post_init__(self) -> None:
        window_s = (WOMD_NUM_STEPS - 1) * WOMD_DT
        if self.window_stride_s < window_s / 2 - 1e-9:
            raise ConfigError(
                f"scenes.window_stride_s: windows may overlap by at most half, so "
                f"the stride must be >= {window_s / 2:.2f} s, got "
                f"{self.window_stride_s}"
            )
        _positive("scenes.warmup_s", self.warmup_s, strict=False)
        _positive("scenes.radius_m", self.radius_m)
        if self.map_half_size_m < self.radius_m:
            raise ConfigError(
                f"scenes.map_half_size_m: must be >= scenes.radius_m "
                f"({self.radius_m}), got {self.map_half_size_m}"
            )
        if not 1 <= self.max_tracks_to_predict <= 8:
            raise ConfigError(
                f"scenes.max_tracks_to_predict: allowed 1..8 (WOMD), got "
                f"{self.max_tracks_to_predict}"
            )
        if self.max_tracks < 2 or self.max_sdcs_per_window < 1:
            raise ConfigError("scenes.max_tracks must be >= 2 and scenes.max_sdcs_per_window >= 1")


@dataclass(frozen=True)
class SplitConfig:
    """One output split; ``num_scenes=None`` takes ``fraction`` of the top-level total."""

    name: str
    num_scenes: int | None
    fraction: float


@dataclass(frozen=True)
class GenerateConfig:
    """Everything one dataset build needs; ``splits`` is resolved to fixed scene counts."""

    output_dir: str
    seed: int
    num_scenes: int
    scenes_per_shard: int
    workers: int
    splits: Sequence[SplitConfig]
    network: NetworkConfig
    demand: DemandConfig
    scenes: WindowConfig

    def __post_init__(self) -> None:
        if self.scenes_per_shard < 1:
            raise ConfigError(f"scenes_per_shard: must be >= 1, got {self.scenes_per_shard}")
        if self.workers < 1:
            raise ConfigError(f"workers: must be >= 1, got {self.workers}")
        if self.num_scenes < 0:
            raise ConfigError(f"num_scenes: must be >= 0, got {self.num_scenes}")
        if not 0 <= self.seed < 2**31:
            raise ConfigError(f"seed: allowed 0..2**31-1, got {self.seed}")

    def split_counts(self) -> dict[str, int]:
        """Scenes per split: explicit counts win; the rest share ``num_scenes`` by fraction."""
        fixed = {s.name: int(s.num_scenes) for s in self.splits if s.num_scenes is not None}
        for name, n in fixed.items():
            if n < 0:
                raise ConfigError(f"splits.{name}.num_scenes: must be >= 0, got {n}")
        free = [s for s in self.splits if s.num_scenes is None]
        total_frac = sum(s.fraction for s in free)
        counts = dict(fixed)
        if free:
            if total_frac <= 0:
                raise ConfigError(
                    "splits.*.fraction: the splits without num_scenes need positive fractions"
                )
            raw = [self.num_scenes * s.fraction / total_frac for s in free]
            base = [int(r) for r in raw]
            order = sorted(range(len(free)), key=lambda i: (base[i] - raw[i], i))
            for i in order[: self.num_scenes - sum(base)]:
                base[i] += 1
            counts.update({s.name: b for s, b in zip(free, base, strict=True)})
        return {s.name: counts[s.name] for s in self.splits}


def _number(cfg: DictConfig, key: str, kind: type = int):
    """``cfg[key]`` as ``kind``; a ``ConfigError`` naming the key when it is not one."""
    from omegaconf import OmegaConf

    value = OmegaConf.select(cfg, key)
    try:
        if kind is int and (isinstance(value, bool) or float(value) != int(float(value))):
            raise ValueError
        return kind(value)
    except (TypeError, ValueError):
        raise ConfigError(
            f"{key}: expected {'an integer' if kind is int else 'a number'}, got {value!r}"
        ) from None


def build_config(cfg: DictConfig) -> GenerateConfig:
    """Typed, validated settings from the composed Hydra config (``conf/generate.yaml``), for
    ``drope-generate``, ``drope-bench generate`` and the tests alike."""
    from hydra.utils import instantiate

    splits = []
    for name, split in cfg.splits.items():
        unknown = set(split) - {"num_scenes", "fraction"}
        if unknown:
            raise ConfigError(
                f"splits.{name}: unknown keys {sorted(unknown)}; allowed are "
                "['fraction', 'num_scenes']"
            )
        count = None if split.num_scenes is None else _number(cfg, f"splits.{name}.num_scenes")
        splits.append(SplitConfig(str(name), count, _number(cfg, f"splits.{name}.fraction", float)))
    return GenerateConfig(
        output_dir=str(cfg.output_dir),
        seed=_number(cfg, "seed"),
        num_scenes=_number(cfg, "num_scenes"),
        scenes_per_shard=_number(cfg, "scenes_per_shard"),
        workers=_number(cfg, "workers"),
        splits=splits,
        network=instantiate(cfg.network, _convert_="all"),
        demand=instantiate(cfg.demand, _convert_="all"),
        scenes=instantiate(cfg.scenes, _convert_="all"),
    )
