"""The harness core: run folders, write-once cells and fits, resume, and the path of one cell.

* :mod:`benchmarks.harness.config`: :class:`~benchmarks.harness.config.HarnessConfig` and the harness's errors.
* :mod:`benchmarks.harness.storage`: atomic write-once files, run settings that a resume must match.
* :mod:`benchmarks.harness.cells`: a cell's demonstrations, its fit (made once, then loaded) and its evaluation.
"""
