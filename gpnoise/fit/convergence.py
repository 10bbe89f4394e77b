"""When a NUTS posterior has converged, and how long to sample again when it has not.

A posterior has converged when every parameter's rank-normalised split r_hat is below MAX_R_HAT and its bulk
ESS at least MIN_ESS (Vehtari, Gelman, Simpson, Carpenter & Burkner 2021, "Rank-normalization, folding, and
localization: an improved R-hat"). Split r_hat compares the chains' own spread with the spread of their means,
and a chain of n draws with autocorrelation time tau has a mean about tau / n as uncertain as one draw: r_hat
is near 1 + tau / n, about 1 + 1 / (ESS per chain). So chains with fewer than about 100 effective draws each
stay above 1.01 however many of them are pooled, and a retry must make them longer (:func:`next_run`).
"""

from __future__ import annotations

import math

__all__ = ["CHAIN_ESS_MARGIN", "SEPARATE_R_HAT", "converged", "convergence", "next_run", "unconverged"]

#: Converged: every r_hat below MAX_R_HAT and every bulk ESS at least MIN_ESS.
MAX_R_HAT, MIN_ESS = 1.01, 400.0
#: Chains with an r_hat across them of at least SEPARATE_R_HAT while each agrees with itself (the r_hat of its two
#: halves below SEPARATE_R_HAT) sit in separate modes, which longer runs do not mix (periodic+white on fr1_xyz:
#: r_hat 2.10 across four chains, 1.007-1.053 within each); :func:`gpnoise.stack_chains` weights such chains.
SEPARATE_R_HAT = 1.1
#: A longer retry aims at CHAIN_ESS_MARGIN times the effective draws a chain that r_hat (1 / (MAX_R_HAT - 1))
#: and the bulk ESS (MIN_ESS / chains) ask for, because an ESS estimated from a few hundred draws a chain is
#: itself uncertain (exponential+white on fr1_xyz: 164, 259 and 310 at 4 x (300 + 300) with seeds 0, 1, 2).
CHAIN_ESS_MARGIN = 1.5


def convergence(tree) -> tuple[float, float]:
    """(worst r_hat, least bulk ESS) over a posterior's parameters (``tree``: a DataTree with a posterior)."""
    import arviz as az

    summary = az.summary(tree, var_names=list(tree["posterior"].data_vars), round_to="none")
    return float(summary["r_hat"].max()), float(summary["ess_bulk"].min())


def converged(tree) -> bool:
    """Whether every parameter's r_hat is below MAX_R_HAT and its bulk ESS at least MIN_ESS."""
    r_hat, ess = convergence(tree)
    return r_hat < MAX_R_HAT and ess >= MIN_ESS


def unconverged(tree, label: str) -> str | None:
    """Why a NUTS posterior has not converged, in one line, or None when it has (:func:`converged`).

    The line names the worst r_hat and the least bulk ESS with their parameters, the run's chains x draws, and
    what to do: when the chains each agree with themselves (:func:`gpnoise.fit.stacking.within_chain_r_hat`
    below SEPARATE_R_HAT) but not with each other (r_hat at least SEPARATE_R_HAT), they sit in separate modes
    and :func:`gpnoise.stack_chains` weights them; otherwise sample longer.
    """
    import arviz as az

    from gpnoise.fit.stacking import within_chain_r_hat

    posterior = tree["posterior"]
    summary = az.summary(tree, var_names=list(posterior.data_vars), round_to="none")
    r_hat, ess = summary["r_hat"], summary["ess_bulk"]
    defined = bool(r_hat.notna().any())  # one chain (or too few draws): no r_hat at all, and so not converged
    if defined and float(r_hat.max()) < MAX_R_HAT and float(ess.min()) >= MIN_ESS:
        return None
    chains, draws = posterior.sizes["chain"], posterior.sizes["draw"]
    worst = f"r_hat {float(r_hat.max()):.3f} ({r_hat.idxmax()})" if defined else (
        "no r_hat (one chain)" if chains < 2 else "no r_hat (too few draws)")  # fmt: skip
    least = f"bulk ESS {float(ess.min()):.0f} ({ess.idxmin()})" if ess.notna().any() else "no bulk ESS (too few draws)"
    line = (f"NUTS {label} has not converged over {chains} x {draws} draws: {worst}, {least}; converged means "
            f"r_hat < {MAX_R_HAT} and bulk ESS >= {MIN_ESS:.0f}")  # fmt: skip
    if defined and chains >= 2 and draws >= 4 and float(r_hat.max()) >= SEPARATE_R_HAT:
        data = posterior.to_dataset()
        own = max(within_chain_r_hat(data.isel(chain=[chain])) for chain in range(chains))
        if own < SEPARATE_R_HAT:
            return (f"{line}; each chain agrees with itself (r_hat of its halves at most {own:.3f}) but not with the "
                    "others: they sit in separate modes, which longer runs do not mix; weight them with "
                    "gpnoise.stack_chains")  # fmt: skip
    return f"{line}; sample longer (draws, or retries) before trusting its summaries or its PSIS-LOO"


def next_run(tree, chains: int, max_draws: int) -> int | None:
    """Draws a chain for the next run of ``chains`` chains of a posterior that has not converged, or None.

    When its chains have fewer than CHAIN_ESS_MARGIN / (MAX_R_HAT - 1) effective draws each (r_hat's need),
    a longer run that replaces the posterior, sized from the per-chain ESS so far to CHAIN_ESS_MARGIN times
    what r_hat and the bulk ESS of ``chains`` chains ask for (in hundreds, at most ``max_draws``; None when
    the chains already have ``max_draws``). Otherwise (r_hat's noise, a chain apart, or too few chains for the
    ESS) the same length, so that the new chains are pooled with these (:func:`gpnoise.pool_chains`).
    """
    total, draws = tree["posterior"].sizes["chain"], tree["posterior"].sizes["draw"]
    per_chain = max(convergence(tree)[1], 1.0) / total
    if per_chain >= CHAIN_ESS_MARGIN / (MAX_R_HAT - 1.0):
        return draws
    if draws >= max_draws:
        return None
    wanted = CHAIN_ESS_MARGIN * max(1.0 / (MAX_R_HAT - 1.0), MIN_ESS / chains)
    return min(100 * math.ceil(draws * wanted / per_chain / 100), max_draws)
