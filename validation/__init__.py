"""Validation against SUMO: the libsumo layer (process isolation, SUMO command line,
departure replay, benchmark) that the SUMO backend and the cross-check scripts build on.

Modules: :mod:`.isolation` (spawned-process runner), :mod:`.sumo_runtime` (finding SUMO,
its command line), :mod:`.replay` (replaying a departure list), :mod:`.bench_sumo`
(Colorado stepping benchmark). Nothing here imports libsumo at package import time.
"""
