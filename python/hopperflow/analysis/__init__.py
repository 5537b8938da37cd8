"""Analysis of hopper measurements: pure functions on numpy arrays (no engine needed).

Everything here works on arrays that :mod:`hopperflow.measure` records (or on synthetic data),
so the measurements of any run folder can be re-analysed from Python::

    from hopperflow import analysis as an
    data = an.load_run("runs/reproduce/stiff/r_f-3")        # arrays of every measurement
    f = data["forces"]["fnorm"]; P = an.distribution(f / f.mean(), bins=40, range_=(0, 5))
    rate = an.flow_rate(*an.flow_samples(data["flow"]), t0=10.0)

Units are the paper's (d, m, tau = sqrt(d/g)). Contents:

- uncertainties: :func:`block_average` (Flyvbjerg-Petersen blocking with the automatic block
  choice of Lee et al. 2011), :func:`jackknife_blocks`;
- flow: :func:`flow_rate` (grains and mass per tau from cumulative counts, with the block
  error), :func:`fit_beverloo` (M = C (r_f - w d)^(5/2), C and w with errors);
- distributions: :func:`distribution` (histogram density with Poisson errors, optionally of
  the values normalised by their mean, as P(f) and P(i)), :func:`log_distribution`,
  :func:`fraction_below` (the weight at small f, with a block error), :func:`tail_fit`
  (log P = a - b x^c on a histogram: c = 1 exponential, c > 1 faster than exponential),
  :func:`tail_test` (the same family by maximum likelihood on the values, the exponential
  tested against it by the likelihood ratio: faster, slower or exponential, with a p-value),
  :func:`power_law_mle` and :func:`power_law_binned` (P(tau_c) ~ tau_c^-alpha),
  :func:`windows_over_time` (P(f) over time), :func:`trend` (a weighted slope with error);
- space: :func:`wall_radius` (the cone and cylinder at a height), :func:`bin_profile` / :func:`profile` (v_z(r) in height bands),
  :func:`pair_correlation` (periodic box), :func:`relative_pair_correlation` (a subset
  against all points, free of edge effects), :func:`subset_clustering_test` (are the most
  rapidly colliding grains closer to each other than random grains?),
  :func:`rapid_collider_test` (that test on the collision counts of a run);
- tracers: :func:`band_descent` (Fig. 1's band: a plug in the cylinder, drawn out in the
  funnel?);
- run folders: :func:`load_run`, :func:`flow_samples`.

The package's modules, each importing only those above it: :mod:`.uncertainty`, :mod:`.flow`,
:mod:`.distributions`, :mod:`.space`, :mod:`.tracers` and :mod:`.runs`.
"""

from __future__ import annotations

from hopperflow.analysis.distributions import (
    Distribution,
    PowerLawFit,
    TailFit,
    TailTest,
    distribution,
    fraction_below,
    log_distribution,
    power_law_mle,
    tail_fit,
    tail_test,
)
from hopperflow.analysis.flow import (
    BeverlooFit,
    FlowRate,
    fit_beverloo,
    flow_rate,
    flow_samples,
)
from hopperflow.analysis.runs import (
    load_run,
)
from hopperflow.analysis.space import (
    ClusteringTest,
    RapidColliders,
    bin_profile,
    height_radius_strata,
    pair_correlation,
    power_law_binned,
    profile,
    rapid_collider_test,
    relative_pair_correlation,
    subset_clustering_test,
    trend,
    wall_radius,
    windows_over_time,
)
from hopperflow.analysis.tracers import (
    BandDescent,
    BandFrame,
    band_descent,
)
from hopperflow.analysis.uncertainty import (
    BlockResult,
    block_average,
    jackknife_blocks,
)

__all__ = [
    "BandDescent",
    "BandFrame",
    "BeverlooFit",
    "BlockResult",
    "ClusteringTest",
    "Distribution",
    "FlowRate",
    "PowerLawFit",
    "RapidColliders",
    "TailFit",
    "TailTest",
    "band_descent",
    "bin_profile",
    "block_average",
    "distribution",
    "fit_beverloo",
    "flow_rate",
    "flow_samples",
    "fraction_below",
    "height_radius_strata",
    "jackknife_blocks",
    "load_run",
    "log_distribution",
    "pair_correlation",
    "power_law_binned",
    "power_law_mle",
    "profile",
    "rapid_collider_test",
    "relative_pair_correlation",
    "subset_clustering_test",
    "tail_fit",
    "tail_test",
    "trend",
    "wall_radius",
    "windows_over_time",
]
