"""Monte Carlo campaigns: ``uam-sitl campaign`` (docs/CONTROL.md, "Campaigns").

N plant samples are drawn from one seeded generator (``sampling``), every sample is flown with every
controller and every sweep value in the in-process loop on a Dask cluster (``runner``), each finished
flight is stored as its own parquet part and merged into ``results.parquet`` (``storage``), and the
paired statistics (``stats``) and plots (``plots``) are written beside it. ``sitl`` flies some samples
through the real processes to check that the in-process numbers are the stack's; ``cli`` is the
command.
"""
