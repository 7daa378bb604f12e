"""The run lifecycle, one module per concern (nothing is imported here, so ``geo_transfer.results`` can read records
without torch):

- :mod:`~geo_transfer.run.prepare`: every check and change of a config before any data is read (``prepare_config``);
- :mod:`~geo_transfer.run.schema`: the type and range of every config key;
- :mod:`~geo_transfer.run.budget`: the training budget (epochs per size, stopping rule) and :mod:`~geo_transfer.run.stopping`,
  the authors' stopping rule;
- :mod:`~geo_transfer.run.training`: the Lightning wiring of ``train.py`` and ``evaluate.py``;
- :mod:`~geo_transfer.run.record`: the run record (``metrics.json``, ``failed.json``, ``interrupted.json``): its
  schema, writer and reader;
- :mod:`~geo_transfer.run.naming`: run and sweep directory names, and the config resolvers that give them;
- :mod:`~geo_transfer.run.resume`: skip, resume or start afresh;
- :mod:`~geo_transfer.run.lock`: one process per run directory, and which rank writes;
- :mod:`~geo_transfer.run.stored_config`: the config stored in every checkpoint, its writer beside its readers;
- :mod:`~geo_transfer.run.checkpoints`: checkpoint files written atomically, and run directories that moved;
- :mod:`~geo_transfer.run.preemption`, :mod:`~geo_transfer.run.finite`, :mod:`~geo_transfer.run.tensorboard`: the
  callbacks every run carries (stop signals, non-finite values, validation panels);
- :mod:`~geo_transfer.run.sweeps`, :mod:`~geo_transfer.run.plan`: sweeps (the retry rule, completed jobs left out) and
  their sizing before submission (``python -m geo_transfer.run.sweeps plan``);
- :mod:`~geo_transfer.run.cli`: the error path and the Hydra callback shared by ``train.py`` and ``evaluate.py``.
"""
