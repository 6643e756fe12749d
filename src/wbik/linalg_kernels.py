"""The fastmath flags of wbik's compiled (numba) kernels; their one user is
:mod:`wbik.collision.kernels` (the cascade and the manipulability index run in the native core,
:mod:`wbik.native`)."""

from __future__ import annotations

#: The fastmath flags of every wbik kernel: reassociation and fused multiply-add let the loops
#: vectorise; NaN and inf keep their IEEE meaning (no "nnan"/"ninf"), which the solver's
#: non-finite checks rely on.
FASTMATH = {"reassoc", "contract"}
