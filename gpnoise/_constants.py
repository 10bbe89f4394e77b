"""Numerical constants shared across gpnoise, in one place so tests and code agree."""

#: Relative jitter added to the diagonal of dense Gram matrices before a Cholesky
#: factorisation (times the largest diagonal entry). Smooth kernels such as the RBF have
#: numerically singular Gram matrices on fine grids; this keeps the factorisation defined.
DENSE_JITTER = 1e-10

#: Two sample times closer than this (relative to the series' time scale) count as equal.
TIME_TOLERANCE = 1e-12

#: Relative tolerance within which a time grid counts as regular (used by the AR window).
REGULAR_GRID_RTOL = 1e-6

#: Gaps equal to within this relative tolerance, or within the rounding of the times they are
#: differences of (GRID_ROUNDING ulps of the largest |t|), share one exact discretisation: a float
#: grid such as 0.1 * arange(T) differs only by rounding, which grows with t. Otherwise each gap
#: gets its own.
EXACT_GRID_RTOL, GRID_ROUNDING = 1e-12, 4.0

#: log(2 pi), used in every Gaussian log density.
LOG_2PI = 1.8378770664093453
