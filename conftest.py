"""Strict JAX settings for every test and doctest (optimistix does the same).

Strict dtype promotion catches constants written in the wrong dtype; rank promotion "raise"
catches reliance on implicit broadcasting. x64 is *not* enabled globally: the float32 code paths
(thresholds, series branches) are the ones most likely to be wrong, so tests opt in to float64
through the `dtype` fixture.
"""

import jax

jax.config.update("jax_numpy_dtype_promotion", "strict")
jax.config.update("jax_numpy_rank_promotion", "raise")
jax.config.update("jax_platforms", "cpu")
