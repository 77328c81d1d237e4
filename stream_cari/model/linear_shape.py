"""The face model's linear shape, mean + B α + C β, at a chosen set of vertex rows.

ICT's identity modes B (one standard deviation each) and expression
blendshapes C (at weight 1) are offsets from the mean face; a face is the mean
plus their combination with identity coefficients α and expression weights β:
the paper's eq. 1 with a PCA basis in place of the sample faces. The fitter
evaluates it at the SMM's rows, the dense builder at the vertices it draws and
the caricature at the 60 sparse points, each with a :class:`LinearShape` of
its own rows.

Over a video the identity settles while the expression changes every frame,
so mean + B α is kept for the last identity asked for and a shape then costs
C β only.

Pure numpy.
"""

from __future__ import annotations

import numpy as np

#: How the bases are laid out. The layout fixes the product and so the order in which each coordinate
#: is summed: another layout rounds the last bits differently, and the output videos with them.
#:
#: * ``"modes_first"``: (K, 3R), α @ B. With every row kept these are views of the model's own
#:   arrays, not a copy of a whole head's modes (the dense meshes).
#: * ``"modes_last"``: (3R, K), B @ α, one matrix–vector product; the rows of a subset are contiguous
#:   blocks (the fitter's rows, chosen anew every frame).
#: * ``"per_row"``: (R, 3, K), numpy's stacked product of a (3 × K) block a row (the caricature's 60
#:   points). It rounds differently from ``"modes_last"``: merging the two would change the caricature.
LAYOUTS = ("modes_first", "modes_last", "per_row")


class LinearShape:
    """mean + B α + C β at chosen rows of a face model's arrays, with mean + B α kept for the last α.

    Parameters
    ----------
    mean : ndarray, shape (V, 3)
        The mean face, model cm: ``FaceModel.neutral`` (float32) or ``SparseModel.mean`` (float64).
    identity : ndarray, shape (K, V, 3)
        Identity modes B, of ``mean``'s dtype.
    expression : ndarray, shape (E, V, 3)
        Expression blendshapes C, of ``mean``'s dtype.
    rows : ndarray of int, shape (R,), optional
        The rows of those arrays to evaluate; default: all V.
    layout : {"modes_first", "modes_last", "per_row"}
        How the bases are held and multiplied (``LAYOUTS``).
    identity_reuse : float
        The largest change of any identity coefficient for which the kept
        mean + B α is reused; 0 reuses it for the same identity only.

    Attributes
    ----------
    mean : ndarray, shape (R, 3)
        The mean face at the rows, in the arrays' dtype. Shapes come out in
        that dtype too; coefficients are cast to it.
    """

    def __init__(self, mean: np.ndarray, identity: np.ndarray, expression: np.ndarray,
                 rows: np.ndarray | None = None, layout: str = "modes_last", identity_reuse: float = 0.0) -> None:
        if layout not in LAYOUTS:
            raise ValueError(f"layout must be one of {LAYOUTS}, got {layout!r}")
        if mean.ndim != 2 or mean.shape[1] != 3:
            raise ValueError(f"mean must have shape (V, 3), got {mean.shape}")
        for name, basis in (("identity", identity), ("expression", expression)):
            if basis.ndim != 3 or basis.shape[1:] != mean.shape:
                raise ValueError(f"{name} must have shape (K, {mean.shape[0]}, 3), got {basis.shape}")
            if basis.dtype != mean.dtype:
                raise ValueError(f"{name} must have mean's dtype {mean.dtype}, got {basis.dtype}")
        if not identity_reuse >= 0.0:
            raise ValueError(f"identity_reuse must be a number >= 0, got {identity_reuse}")
        if rows is not None:
            mean, identity, expression = mean[rows], identity[:, rows], expression[:, rows]
        self.layout = layout
        self.identity_reuse = float(identity_reuse)
        self.mean = mean
        self.identity_count, self.expression_count = int(identity.shape[0]), int(expression.shape[0])
        self._mean = mean.reshape(-1)
        if layout == "modes_first":
            self._identity = identity.reshape(self.identity_count, -1)
            self._expression = expression.reshape(self.expression_count, -1)
        else:
            # Coefficient axis last and contiguous: the modes of any rows are one block.
            self._identity = np.ascontiguousarray(identity.transpose(1, 2, 0))
            self._expression = np.ascontiguousarray(expression.transpose(1, 2, 0))
        self.reset()

    def reset(self) -> None:
        """Drop the kept mean + B α (a new person, or a fresh start)."""
        self._identity_key: np.ndarray | None = None
        self._neutral: np.ndarray | None = None

    def neutral(self, identity: np.ndarray) -> np.ndarray:
        """mean + B α at every row; shape (R, 3), the arrays' dtype, model cm; read-only (it is kept).

        Parameters
        ----------
        identity : ndarray, shape (K,)
            α, standard deviations.
        """
        identity = self._coefficients(identity, self.identity_count, "identity")
        if not self._holds(identity):
            if self.layout == "modes_first":
                neutral = (self._mean + identity @ self._identity).reshape(-1, 3)
            elif self.layout == "modes_last":
                neutral = (self._mean + self._identity.reshape(-1, self.identity_count) @ identity).reshape(-1, 3)
            else:
                neutral = self.mean + self._identity @ identity
            neutral.flags.writeable = False
            self._neutral, self._identity_key = neutral, identity.copy()
        return self._neutral

    def shape(self, identity: np.ndarray, expression: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        """mean + B α + C β; shape (n, 3), the arrays' dtype, model cm.

        Parameters
        ----------
        identity : ndarray, shape (K,)
            α, standard deviations.
        expression : ndarray, shape (E,)
            β, blendshape weights.
        rows : ndarray of int, shape (n,), optional
            Positions among this shape's R rows; default: all of them.
        """
        neutral = self.neutral(identity)
        expression = self._coefficients(expression, self.expression_count, "expression")
        if self.layout == "modes_first":
            shape = (neutral.reshape(-1) + expression @ self._expression).reshape(-1, 3)
            return shape if rows is None else shape[rows]
        modes = self._expression if rows is None else self._expression[rows]
        base = neutral if rows is None else neutral[rows]
        if self.layout == "modes_last":
            return base + (modes.reshape(-1, self.expression_count) @ expression).reshape(-1, 3)
        return base + modes @ expression

    def _coefficients(self, values: np.ndarray, count: int, name: str) -> np.ndarray:
        values = np.asarray(values, self._mean.dtype)
        if values.shape != (count,):
            raise ValueError(f"{name} must have shape ({count},), got {values.shape}")
        return values

    def _holds(self, identity: np.ndarray) -> bool:
        """Whether the kept mean + B α stands for ``identity``."""
        key = self._identity_key
        if key is None:
            return False
        if self.identity_reuse:
            moved = np.abs(identity - key).max()
            return not moved > self.identity_reuse
        return np.array_equal(key, identity)
