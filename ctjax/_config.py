"""Precision policy: ctjax computes in float64, always.

Closed-loop dynamics needs float64 (Newton tolerances of 1e-12, round-off agreement
between two formulations).  Importing ctjax enables ``jax_enable_x64``; every public
entry point calls :func:`ensure_x64`, so a user who turns it off again gets an error,
never silent float32 results.
"""

import jax

jax.config.update("jax_enable_x64", True)


class PrecisionError(RuntimeError):
    """Raised when JAX's 64-bit mode has been switched off after importing ctjax."""


def ensure_x64() -> None:
    """Raise :class:`PrecisionError` unless ``jax_enable_x64`` is on."""
    if not jax.config.jax_enable_x64:
        raise PrecisionError(
            "ctjax needs float64: jax_enable_x64 was switched off after importing ctjax. "
            "Remove the jax.config.update('jax_enable_x64', False) call (or the "
            "JAX_ENABLE_X64=0 setting)."
        )
