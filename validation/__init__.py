"""Validation against SUMO: the libsumo layer (process isolation, SUMO command line,
departure replay, benchmark), the SUMO backend and the cross-check scripts built on it.

Modules: :mod:`.isolation` (spawned-process runner), :mod:`.sumo_runtime` (finding SUMO,
its command line), :mod:`.replay` (replaying a departure list), :mod:`.bench_sumo`
(Colorado stepping benchmark), :mod:`.sumo_backend` (:class:`~.sumo_backend.SumoEngine`,
the engine's interface on libsumo), :mod:`.bench_sumo_backend` (its stepping speed
against a plain replay), and ``narl validate``: :mod:`.crosscheck` runs :mod:`.sweep` (its
settings, runs and results CSV), :mod:`.agreement` (the statistics) and :mod:`.report`
(report.md and plots). Nothing here imports libsumo at package import time.
"""
