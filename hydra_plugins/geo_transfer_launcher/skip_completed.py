"""Submitit launchers that leave a sweep's completed jobs out of the submission.

``hydra/launcher=slurm`` and ``hydra/launcher=submitit_local`` use these: a job whose directory
holds ``metrics.json`` is not submitted (so it asks the cluster for nothing) and is reported as
completed; every other job is submitted as by the plain submitit launchers
(:func:`geo_transfer.run.sweeps.split_completed`). Hydra accepts launcher plugins only from the
``hydra_plugins`` package, hence this module's place.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

from hydra.core.utils import JobReturn, JobStatus
from hydra_plugins.hydra_submitit_launcher import submitit_launcher as _submitit

log = logging.getLogger(__name__)


class _SkipCompleted:
    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
        from geo_transfer.run.sweeps import split_completed

        pending, completed = split_completed(
            self.config, self.hydra_context.config_loader, job_overrides, initial_job_idx
        )
        for i, out in completed.items():
            log.info("\t#%d : completed (%s holds metrics.json): not submitted", initial_job_idx + i, out)
        if len(pending) < len(job_overrides):
            log.info("submitting %d of %d jobs; the others are completed", len(pending), len(job_overrides))
        # Submitted jobs are numbered by their position among the pending ones; split_completed only
        # leaves jobs out when the job directories do not depend on that number.
        submitted = iter(super().launch([job_overrides[i] for i in pending], initial_job_idx) if pending else [])
        return [
            JobReturn(overrides=list(job_overrides[i]), working_dir=str(completed[i]), status=JobStatus.COMPLETED)
            if i in completed else next(submitted)
            for i in range(len(job_overrides))
        ]


class SkipCompletedSlurmLauncher(_SkipCompleted, _submitit.SlurmLauncher):
    """:class:`SlurmLauncher` that does not submit completed jobs."""


class SkipCompletedLocalLauncher(_SkipCompleted, _submitit.LocalLauncher):
    """:class:`LocalLauncher` that does not start completed jobs."""
