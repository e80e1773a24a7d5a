"""The entry points: one Hydra or argparse app per command, their runtime and the config schema.

``train`` / ``eval`` / ``preprocess`` / ``generate`` (Hydra, through :mod:`.runtime`),
``wosac`` and ``womd`` (argparse), ``quickstart`` (the chain of the Hydra apps), ``config``
(schemas, resolvers, :func:`~drope_traj.apps.config.compose`). Apps sit on top of the import
layers: nothing below imports them.
"""
