"""The data sets of both tasks: the shared pair machinery, one folder per data set, and the data commands.

- ``pairs/``: what every data set builds on. :class:`~geo_transfer.data.pairs.base.PairDataModule` (splits,
  few-shot subsets, loaders); the rigid base :class:`~geo_transfer.data.pairs.rigid_pairs.RigidDataModule`
  (a data set of single images: rigid pairs are made from them); the F base of real image pairs
  :class:`~geo_transfer.data.pairs.fmatrix_pairs.FundamentalDataModule` (a data set that lists calibrated
  :class:`~geo_transfer.data.pairs.view_pairs.ViewPair` from disk) and the F items
  (:mod:`~geo_transfer.data.pairs.fmatrix_dataset`); images and their caches, subsets, correspondences and their
  cache, device augmentation, the build lock of shared caches, text-file parsing.
- One folder per data set, its data module beside its readers: ``kitti/``, ``flyingthings/``, ``imagenette/``,
  ``sample/`` (the embedded photos: rigid tiles and, for ``task=fmatrix``, the planar scenes of ``planar/``).
  ``<name>_official`` modules describe the official release (what ``fetch`` downloads and ``check`` verifies).
- ``commands/``: ``python -m geo_transfer.data fetch|check|prepare`` (:mod:`~geo_transfer.data.commands.main`)
  and the release / tree-check machinery the ``_official`` modules fill in.

A new data set is one folder here plus one ``conf/data/<name>.yaml`` (``docs/extending.md``).
"""
