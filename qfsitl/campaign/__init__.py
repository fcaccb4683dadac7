"""Campaigns: Monte Carlo and grid sweeps over mission fields (``qfsitl campaign``).

The library half, with no simulation in it: the distributions of ``--vary``
(:mod:`~qfsitl.campaign.distributions`), the plan of runs deterministic by (campaign seed,
run index) (:mod:`~qfsitl.campaign.plan`), the table of parameters and metrics
(:mod:`~qfsitl.campaign.table`), the output directory that lets a campaign resume
(:mod:`~qfsitl.campaign.store`), the summary (:mod:`~qfsitl.campaign.summary`) and the plots
(:mod:`~qfsitl.campaign.plots`). Flying the runs, locally or on a Dask cluster, is composition
(``qfsitl.compose.campaign``).
"""
