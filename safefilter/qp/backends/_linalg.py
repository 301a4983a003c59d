"""The 3 × 3 symmetric solve shared by the scalar and the vectorized exact solvers."""

from __future__ import annotations

__all__ = ["cofactors_3", "solve_cofactors_3"]


def cofactors_3(a, b_, c, d, e, f):
    """Cofactors (c00, c01, c02, c11, c12, c22) and determinant of the symmetric 3 × 3 matrix
    ``[[a, b, c], [b, d, e], [c, e, f]]`` — floats or numpy arrays alike (the batch solver shares it)."""
    c00 = d * f - e * e
    c01 = c * e - b_ * f
    c02 = b_ * e - c * d
    det = a * c00 + b_ * c01 + c * c02
    return (c00, c01, c02, a * f - c * c, b_ * c - a * e, a * d - b_ * b_), det


def solve_cofactors_3(cof, det, r):
    """``G⁻¹ r`` from :func:`cofactors_3` (floats or arrays)."""
    c00, c01, c02, c11, c12, c22 = cof
    r0, r1, r2 = r
    return [
        (c00 * r0 + c01 * r1 + c02 * r2) / det,
        (c01 * r0 + c11 * r1 + c12 * r2) / det,
        (c02 * r0 + c12 * r1 + c22 * r2) / det,
    ]
