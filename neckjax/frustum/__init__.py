"""Foam-filled conical frustum under axial crushing: kinematically admissible three-limb folding
model with shell-foam penetration and friction (thesis ch. 7; Yang et al., Int. J. Crashworthiness
23 (2018) 581-592, doi:10.1080/13588265.2017.1359462), its (m, h) minimisation, crashworthiness
indicators and absorber design. SI units inside. Equations: ``docs/frustum.md``.
"""

from neckjax.frustum.crush import crush_history as crush_history
from neckjax.frustum.crush import fold_mean_force as fold_mean_force
from neckjax.frustum.crush import history_curve as history_curve
from neckjax.frustum.crush import instantaneous_force as instantaneous_force
from neckjax.frustum.crush import work_at as work_at
from neckjax.frustum.indicators import curve_indicators as curve_indicators
from neckjax.frustum.indicators import frustum_indicators as frustum_indicators
from neckjax.frustum.optimize import optimal_fold as optimal_fold
from neckjax.frustum.optimize import optimise_designs as optimise_designs
from neckjax.frustum.optimize import optimum_sensitivities as optimum_sensitivities
from neckjax.frustum.params import CrushOptions as CrushOptions
from neckjax.frustum.params import FrustumDesign as FrustumDesign
from neckjax.frustum.params import table_7_1 as table_7_1
