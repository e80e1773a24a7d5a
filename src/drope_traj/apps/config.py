"""Structured-config schemas and checks for the Hydra apps (train, eval).

Two layers catch a bad config at start-up, before any data is read:

* the top level of ``train.yaml`` / ``eval.yaml`` is a dataclass registered in Hydra's
  ``ConfigStore`` (``train_schema`` / ``eval_schema``), so a misspelt top-level key or a wrong
  type (``seed=abc``) fails at composition with the key's name;
* :func:`validate_targets` walks every node with a ``_target_`` and checks its keys against the
  target's signature (a misspelt ``trainer.max_epoch`` or ``model.net.dimm``) and primitive
  values against the annotations (``trainer.max_epochs=abc``), naming the full key.

The second layer is derived from the code itself, so the schemas never drift from the classes
they describe, whichever group (data, model, trainer, logger, ...) the node comes from.

:func:`register` stores the schemas and the OmegaConf resolvers the configs use
(``drope.project_root``, ``drope.num_actions``); the apps' runtime calls it before Hydra composes,
and :func:`compose` (for benchmarks, notebooks and tests) calls it before composing. Importing this
module registers nothing.
"""

from __future__ import annotations

import inspect
import types
import typing
from dataclasses import dataclass, field
from typing import Any

import hydra
from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, ListConfig, OmegaConf

from drope_traj.core.errors import ConfigValueError
from drope_traj.core.paths import CONF_DIR, PROJECT_ROOT

_HYDRA_KEYS = {"_target_", "_partial_", "_recursive_", "_convert_", "_args_"}


@dataclass
class PathsConfig:
    root_dir: str = "???"
    data_dir: str = "???"
    log_dir: str = "???"
    output_dir: str = "???"
    work_dir: str = "???"


@dataclass
class ExtrasConfig:
    ignore_warnings: bool = False
    print_config: bool = True


@dataclass
class TrainConfig:
    """Top level of ``train.yaml``; the groups are checked by :func:`validate_targets`."""

    task_name: str = "train"
    tags: list[str] = field(default_factory=lambda: ["dev"])
    train: bool = True
    test: bool = False
    ckpt_path: str | None = None
    init_from: str | None = None
    seed: int | None = None
    optimized_metric: str | None = None
    data: Any = None
    model: Any = None
    trainer: Any = None
    callbacks: Any = None
    logger: Any = None
    paths: PathsConfig = field(default_factory=PathsConfig)
    extras: ExtrasConfig = field(default_factory=ExtrasConfig)


@dataclass
class EvalConfig:
    """Top level of ``eval.yaml``."""

    task_name: str = "eval"
    tags: list[str] = field(default_factory=lambda: ["dev"])
    ckpt_path: str = "???"
    split: str = "test"
    seed: int | None = None
    num_pictures: int = 4
    gif: bool = True
    progress: Any = None
    submission: Any = None
    data: Any = None
    model: Any = None
    trainer: Any = None
    logger: Any = None
    # Training callbacks, the weights a fine-tuning experiment starts from (init_from) and
    # whether drope-train tests after fitting (test); drope-eval ignores them, so that one
    # experiment composes for both apps.
    callbacks: Any = None
    init_from: str | None = None
    test: bool = False
    paths: PathsConfig = field(default_factory=PathsConfig)
    extras: ExtrasConfig = field(default_factory=ExtrasConfig)


def register() -> None:
    """Store the schemas and resolvers (idempotent)."""
    cs = ConfigStore.instance()
    cs.store(name="train_schema", node=TrainConfig)
    cs.store(name="eval_schema", node=EvalConfig)
    if not OmegaConf.has_resolver("drope.project_root"):
        OmegaConf.register_new_resolver("drope.project_root", lambda: str(PROJECT_ROOT))
    if not OmegaConf.has_resolver("drope.num_actions"):
        OmegaConf.register_new_resolver("drope.num_actions", _num_actions)


def _num_actions(action_space: DictConfig) -> int:
    """Vocabulary size of an action-space config node (instantiated to ask it)."""
    return int(hydra.utils.instantiate(action_space).num_actions)


_PRIMITIVES = (bool, int, float, str)


def _allowed_types(annotation: Any) -> tuple[type, ...] | None:
    """The primitive types an annotation admits, or None when it admits anything else too."""
    if annotation in _PRIMITIVES:
        return (float, int) if annotation is float else (annotation,)
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        out: list[type] = []
        for arg in typing.get_args(annotation):
            if arg is type(None):
                out.append(type(None))
                continue
            sub = _allowed_types(arg)
            if sub is None:
                return None
            out.extend(sub)
        return tuple(out)
    return None


def _signature(target: str) -> inspect.Signature | None:
    obj = hydra.utils.get_object(target)
    try:
        return inspect.signature(obj)
    except (TypeError, ValueError):  # builtins without a Python signature
        return None


def _hints(obj: Any) -> dict[str, Any]:
    """Resolved annotations of ``obj`` (empty where they cannot be resolved)."""
    try:
        return typing.get_type_hints(obj)
    except (TypeError, NameError, AttributeError):
        return {}


def _forwarded(obj: Any, params: dict[str, inspect.Parameter], hints: dict[str, Any]) -> None:
    """Add to ``params`` / ``hints`` what a project class's ``**kwargs`` passes to its base.

    A ``drope_traj`` class whose ``__init__`` takes ``**kwargs`` hands them to the base's
    ``__init__`` (the attention variants declare only their own options), so the base's
    parameters are the class's too, except the ones it names in ``withheld_options``. Other
    ``**kwargs`` (a logger's, say) go anywhere and stay open.
    """
    withheld = set(getattr(obj, "withheld_options", ())) if isinstance(obj, type) else set()
    owner = obj
    while isinstance(owner, type) and any(p.kind is p.VAR_KEYWORD for p in params.values()):
        defining = next(c for c in owner.__mro__ if "__init__" in vars(c))  # has the **kwargs
        owner = next(c for c in defining.__mro__[1:] if "__init__" in vars(c))
        if not defining.__module__.startswith("drope_traj.") or owner is object:
            return
        base = dict(list(inspect.signature(owner.__init__).parameters.items())[1:])  # no self
        for name in [n for n, p in params.items() if p.kind is p.VAR_KEYWORD]:
            del params[name]
        for name, param in base.items():
            if name not in withheld:
                params.setdefault(name, param)
        for name, hint in _hints(owner.__init__).items():
            hints.setdefault(name, hint)


#: Lower bounds of optimiser settings, whatever the optimiser (name -> (bound, strict)): a
#: negative learning rate is caught here, naming the key, not by a traceback from the optimiser's
#: constructor when Lightning builds it.
_LOWER_BOUNDS = {
    "lr": (0.0, True),
    "max_lr": (0.0, True),
    "weight_decay": (0.0, False),
    "eps": (0.0, False),
}


def _check_node(node: DictConfig, key: str, errors: list[str]) -> None:
    sig = _signature(node["_target_"])
    if sig is None:
        return
    obj = hydra.utils.get_object(node["_target_"])
    params = dict(sig.parameters)
    hints = _hints(obj.__init__) or _hints(obj)
    _forwarded(obj, params, hints)
    has_var_kw = any(p.kind is p.VAR_KEYWORD for p in params.values())
    for name in node:
        if name in _HYDRA_KEYS:
            continue
        full = f"{key}.{name}" if key else str(name)
        if name not in params:
            if not has_var_kw:
                errors.append(f"{full}: {node['_target_']} has no argument {name!r}")
            continue
        if OmegaConf.is_missing(node, name):
            continue
        value = node[name]
        allowed = _allowed_types(hints.get(name, params[name].annotation))
        if allowed and (isinstance(value, _PRIMITIVES) or value is None):
            ok = isinstance(value, allowed) and not (
                isinstance(value, bool) and bool not in allowed
            )
            if not ok:
                names = ", ".join(t.__name__ for t in allowed)
                errors.append(f"{full}: expected {names}, got {type(value).__name__} {value!r}")
                continue
        bound = _LOWER_BOUNDS.get(name)
        if bound is not None and isinstance(value, int | float) and not isinstance(value, bool):
            low, strict = bound
            if value < low or (strict and value == low):
                errors.append(
                    f"{full}: expected a number {'>' if strict else '>='} {low:g}, got {value!r}"
                )


def validate_targets(cfg: DictConfig, prefix: str = "") -> None:
    """Check every ``_target_`` node of ``cfg`` against its class or function signature.

    Raises:
        ConfigValueError: (a ``ValueError``) listing every unknown key and every primitive value
            of the wrong type, each with its full key (e.g. ``model.net.dimm``).
    """
    errors: list[str] = []

    def walk(node: Any, key: str) -> None:
        if isinstance(node, DictConfig):
            if "_target_" in node and isinstance(node["_target_"], str):
                _check_node(node, key, errors)
            for k in node:
                if k == "hydra":
                    continue
                walk(node[k], f"{key}.{k}" if key else str(k))
        elif isinstance(node, ListConfig):
            for i, item in enumerate(node):
                walk(item, f"{key}[{i}]")

    walk(cfg, prefix)
    if errors:
        raise ConfigValueError("invalid config:\n  " + "\n  ".join(errors))


def compose(config_name: str | None = "train", overrides: list[str] | None = None) -> DictConfig:
    """The project's config ``conf/<config_name>.yaml`` with ``overrides``, as an app would see it.

    Outside an app (benchmarks, notebooks, tests): registers the schemas and resolvers, then
    composes with Hydra's compose API from the project's config tree.
    """
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    register()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return hydra_compose(config_name, overrides=list(overrides or []))
