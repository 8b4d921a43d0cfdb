"""Test support shipped with the package: nothing here is used by the pipeline itself.

- :mod:`thor.testing.oracles` -- NumPy/SciPy oracles of the Rust kernels (property tests,
  benchmark baselines); imports SciPy, so it is not loaded by ``import thor.testing``.
"""

__all__: list[str] = []
