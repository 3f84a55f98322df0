"""Pure jit/vmap kernels over padded sampled-world arrays.

Conventions (stated once, used by every module here):

* A world is ``points: f32[M 4]`` with rows ``(x, y, z, label)`` in metres,
  floor-aligned (z up, floor at z = 0). Padding rows carry label ``-1`` and
  finite coordinates; they never change any result.
* A batch for one task is ``f32[N M 4]``; many tasks ``f32[T N M 4]``.
* Labels are stored as float32 in the last column and compared after
  rounding to int32.
* Kernels take arrays positionally; options are keyword-only. Anything that
  sets a shape or a branch is static; tolerances and radii stay traced.
* No I/O, no value checks, no Python loops over data: validation lives in
  ``mdjax`` and runs eagerly before the jit boundary.
"""
