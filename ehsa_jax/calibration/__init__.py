r"""Parameter identification from rig data: gradient fit, identifiability, a Bayesian posterior, test design.

Modules: `space` (bijectors and priors), `problem` (the rig tests through the simulator, residuals,
robust loss), `likelihood` (the expected trajectory of the noisy loop and its covariance), `fit`
(Levenberg-Marquardt, adam), `posterior` (identifiability, NUTS on the linearised model),
`full_model` (NUTS on the full model), `design` (rig tests by the Fisher information),
`discrepancy` (model error from reference units).

**Calibration model.** `model_signals` replays the rig tests of `ehsa_jax.rig` through the
simulator's own tick (`ehsa_jax.simulate.simulate_batch`) with ideal converters: noise-free, the
model y0(θ); with noise keys, one realisation of the loop whose quantisers are replaced by their
noise (`likelihood.dithered`). The rig data are made by the full simulator (noise and quantisers
in the loop, RK4, outliers), so the fit is not a self-fit. All rig tests of a unit run as one
batch, open- and closed-loop tests together, each masked past its own length.

**Likelihood** (`likelihood`, docs/design.md "Calibration"). The rig's noise moves the closed-loop
trajectories, so the data are compared with the expected trajectory $y_0(\theta) + \delta$ (δ the
noise-induced shift, by Monte Carlo at the estimate) and whitened by a per-test vector
autoregression fitted to the Monte Carlo realisations; ``likelihood="ideal"`` keeps the
noise-free model with independent residuals of per-group scales (`rescale`) and a temper.

**Parameters** are named by `ehsa_jax.paths` (``"actuator[0].metering.cd"``: actuator 1's) and
mapped from unconstrained ``z`` by a scaled sigmoid onto a box: the tolerance band widened by
`WIDEN` of its width on each side, within the field's metadata range, in log space for
positive scale parameters:
$$ s(\theta) = a + (b - a)\,\sigma(z), \qquad \theta = s \text{ or } e^{s}. $$
Prior: $s \sim \mathcal N(\text{band centre}, (\text{half band}/2)^2)$ (the band is ±2σ),
truncated to the box by the bijector.

**Loss.** Residuals r (whitened, or $(\hat y - y)/\sigma_c$ for the ideal likelihood), robust
loss $\sum \rho_\delta(r)$ (Huber, δ = 3, or Student-t) plus the prior's
$\tfrac12\sum((s - m)/s_d)^2$; `loss` reports it per residual.

**Optimiser.** Levenberg-Marquardt on the IRLS-weighted residual vector, Jacobian by forward
mode (`jacobian`: one JVP per parameter), steps limited in z, several starts one after the other;
the likelihood re-estimated at the best point before each pass; optionally a first phase of optax
adam on the reverse-mode gradient (`jax.checkpoint` per tick). `experiments/bench_calibration.py`
compares it with Nelder-Mead.

**Identifiability.** Gauss-Newton Hessian $H = J^\top W J + $ prior at the optimum: Laplace
standard deviations, correlations (`identifiability`); the same from posterior draws
(`posterior_identifiability`): a parameter is flagged when it sits at its box edge, when the data
shrink its prior sd by less than half, or when it correlates above 0.95 with another.

**Posterior.** blackjax NUTS with a dense mass matrix, in coordinates whitened by the Laplace
covariance. `posterior`: window adaptation and several chains vmapped on the likelihood
*linearised at the optimum*, $r(z) \approx r^* + J (z - z^*)$, the fast option (its error is
checked by `surrogate_check`). `full_posterior`: the full model, every step a simulation of all
rig tests with its forward-mode gradient, warm-started by the linearised run; `compare_posteriors`
gives the linearised posterior's error against it. What the posterior cannot contain, the model's
own error, can be measured on a reference unit of known parameters (`reference_discrepancy`,
`apply_discrepancy`).

**Design** (`design`): the rig tests' fields and durations that maximise a criterion (D, A or E)
of the prior-normalised Fisher information, averaged over units from the tolerance bands, within
the rig's limits (`ehsa_jax.rig_tests`).
"""


from .space import WIDEN as WIDEN
from .space import Space as Space
from .space import make_space as make_space
from .space import to_scale as to_scale
from .space import to_physical as to_physical
from .space import to_unconstrained as to_unconstrained
from .space import log_prior as log_prior
from .space import prior_residuals as prior_residuals
from .space import theta_to_scale as theta_to_scale
from .space import scale_to_theta as scale_to_theta
from .problem import HUBER_DELTA as HUBER_DELTA
from .problem import RigBatch as RigBatch
from .problem import rig_batch as rig_batch
from .problem import model_signals as model_signals
from .problem import Problem as Problem
from .problem import make_problem as make_problem
from .problem import with_space as with_space
from .problem import with_noise as with_noise
from .problem import jacobian as jacobian
from .problem import realisations as realisations
from .likelihood import NoiseModel as NoiseModel
from .likelihood import dithered as dithered
from .likelihood import whiten as whiten
from .likelihood import fit_noise_model as fit_noise_model
from .problem import estimate_noise as estimate_noise
from .problem import rescale as rescale
from .problem import params_at as params_at
from .problem import residuals as residuals
from .problem import batch_loss as batch_loss
from .problem import rho as rho
from .problem import irls_weights as irls_weights
from .problem import objective as objective
from .problem import loss as loss
from .problem import signals_at as signals_at
from .fit import FitResult as FitResult
from .fit import lm_step as lm_step
from .fit import start_points as start_points
from .fit import fit as fit
from .fit import LIKELIHOODS as LIKELIHOODS
from .posterior import FLAG_CORR as FLAG_CORR
from .posterior import FLAG_EDGE as FLAG_EDGE
from .posterior import FLAG_SHRINK as FLAG_SHRINK
from .posterior import Linearisation as Linearisation
from .posterior import linearise as linearise
from .posterior import Surrogate as Surrogate
from .posterior import surrogate as surrogate
from .posterior import surrogate_logdensity as surrogate_logdensity
from .posterior import laplace as laplace
from .posterior import physical_jacobian as physical_jacobian
from .posterior import Posterior as Posterior
from .posterior import posterior as posterior
from .posterior import surrogate_check as surrogate_check
from .posterior import identifiability as identifiability
from .posterior import posterior_identifiability as posterior_identifiability
from .full_model import full_posterior as full_posterior
from .full_model import compare as compare_posteriors
from .posterior import predictive_band as predictive_band
from .discrepancy import reference_discrepancy as reference_discrepancy
from .discrepancy import apply_discrepancy as apply_discrepancy
from ..paths import write_toml as write_toml
