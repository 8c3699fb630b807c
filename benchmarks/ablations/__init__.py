"""Research scripts beside the harness: the Hopper ablation of RMBIL's options and its robustness run.

They evaluate with the harness's :func:`benchmarks.methods.evaluate_returns` on the harness's seed streams
(:mod:`benchmarks.seeds`), so no ablation episode starts where a demonstration or a reference return did.
"""
