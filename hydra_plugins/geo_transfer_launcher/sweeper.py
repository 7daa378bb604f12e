"""The sweeper of every ``-m`` sweep (``hydra/sweeper=counting``, ``conf/hydra/default.yaml``): Hydra's basic
sweeper, except that a failed job neither stops the sweep nor goes unreported.

Each job runs through :func:`geo_transfer.run.cli.run_main`, which records a failure (``failed.json``), logs it and
re-raises it, so that Hydra returns the job as failed. Hydra's basic sweeper would then raise the first failure's
exception once its batch is done, and stop before the next batch. This one lets every batch run, and at the end
raises :class:`geo_transfer.run.cli.SweepFailed` counting the failed jobs and naming the first one's error:
``train.py -m ...`` prints one ``error:`` line and exits non-zero (2 when every failure was bad input, 1 when one
was a bug), so ``train.py -m ... && python -m geo_transfer.results ...`` stops. Every launcher returns Hydra's job
records to the launching process (the submitit launchers too), so the count does not depend on the launcher.
"""

from __future__ import annotations

from collections.abc import Sequence

from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
from hydra.core.utils import JobReturn, JobStatus


class CountingSweeper(BasicSweeper):
    """:class:`BasicSweeper` that runs every batch and reports the failed jobs at the end (module docstring)."""

    def setup(self, **kwargs) -> None:
        super().setup(**kwargs)
        self.failed: list[JobReturn] = []
        self.jobs = 0
        launch = self.launcher.launch

        def counted(job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
            results = list(launch(job_overrides, initial_job_idx))
            self.jobs += len(results)
            for i, r in enumerate(results):
                if r.status == JobStatus.FAILED:
                    self.failed.append(r)
                    # counted here: the basic sweeper would raise its exception once it reads it, and stop
                    results[i] = JobReturn(overrides=r.overrides, cfg=r.cfg, hydra_cfg=r.hydra_cfg,
                                           working_dir=r.working_dir, task_name=r.task_name,
                                           status=JobStatus.COMPLETED, _return_value=None)
            return results

        self.launcher.launch = counted

    def sweep(self, arguments: list[str]):
        from geo_transfer.errors import USER_ERROR_STATUS, GeoTransferError
        from geo_transfer.run.cli import SweepFailed

        returns = super().sweep(arguments)
        if self.failed:
            errors = [r._return_value for r in self.failed]
            status = USER_ERROR_STATUS if all(isinstance(e, GeoTransferError) for e in errors) else 1
            first = f"{type(errors[0]).__name__}: {errors[0]}".splitlines()[0]
            raise SweepFailed(f"{len(self.failed)} of {self.jobs} jobs of the sweep in {self.config.hydra.sweep.dir} "
                              f"failed, each with its failed.json; the first, {_job_dir(self.failed[0])}: {first}",
                              status)
        return returns


def _job_dir(r: JobReturn) -> str:
    """The job's run directory (its overrides where Hydra's record lacks it)."""
    try:
        return str(r.hydra_cfg.hydra.runtime.output_dir)
    except Exception:  # noqa: BLE001 (only for the message)
        return " ".join(r.overrides or []) or "?"
