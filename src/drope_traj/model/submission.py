"""``SubmissionWriter``: collect test rollouts into a WOSAC submission (shards + tar.gz).

Every rolled-out test batch is converted to 10 Hz :class:`~drope_traj.womd.rollouts.
ScenarioRolloutArrays`, paired with its logged scenario (from the shards' log payload, which
validation against the official rules needs) and written by
:func:`drope_traj.womd.submission.write_submission` when the test epoch ends.
"""

from __future__ import annotations

import logging
from pathlib import Path

from lightning import LightningModule, Trainer

from drope_traj.data.batch import SceneBatch
from drope_traj.model.conversion import logged_scenarios, to_scenario_rollouts
from drope_traj.model.rollout import RolloutResult
from drope_traj.model.rollout_callback import RolloutCallback
from drope_traj.womd.arrays import ScenarioArrays
from drope_traj.womd.rollouts import ScenarioRolloutArrays
from drope_traj.womd.submission import SubmissionMetadata, package_submission, write_submission

log = logging.getLogger(__name__)


class SubmissionWriter(RolloutCallback):
    """Write the test rollouts as ``<output_dir>/submission.tar.gz``.

    Args:
        output_dir: where the shards and the archive go.
        metadata: the submission's metadata (account, method name, authors, ...).
        num_rollouts: rollouts per scenario the rules require (WOSAC: 32).
    """

    def __init__(
        self, output_dir: str | Path, metadata: SubmissionMetadata, num_rollouts: int = 32
    ) -> None:
        super().__init__()
        metadata.check()
        self.output_dir, self.metadata, self.num_rollouts = Path(output_dir), metadata, num_rollouts
        self.pairs: list[tuple[ScenarioArrays, ScenarioRolloutArrays]] = []
        self.archive: Path | None = None

    def on_rollout(
        self, trainer: Trainer, stage: str, batch: SceneBatch, rollout: RolloutResult
    ) -> None:
        """Keep the test rollouts of ``batch`` with their logged scenarios (validation: none)."""
        if stage != "test":
            return
        rollouts = to_scenario_rollouts(batch, rollout, trainer.lightning_module.action_space)
        self.pairs.extend(zip(logged_scenarios(batch), rollouts, strict=True))

    def on_test_epoch_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        shards = write_submission(
            self.pairs, self.output_dir, self.metadata, num_rollouts=self.num_rollouts
        )
        self.archive = package_submission(shards, self.output_dir / "submission.tar.gz")
        log.info("submission of %d scenarios: %s", len(self.pairs), self.archive)
