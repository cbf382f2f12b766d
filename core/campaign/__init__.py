"""Training-data campaigns: many resolved DEM runs, resumable, local or on a Dask cluster.

:mod:`.runner` (the coordinator :class:`~granrom.core.campaign.runner.Campaign`, run specs and
records, the manifest), :mod:`.plans` (the profiles and the run lists they expand to),
:mod:`.runs` (the work function of each run kind, executed in a worker), :mod:`.commands`
(``granrom campaign``). See docs/campaign.md.
"""
