"""neckjax: a differentiable JAX simulator of the head and cervical spine in car crashes.

SI units inside (m, kg, s, rad, N, N·m); degrees only inside the Camacho exponent.
float64 is switched on at import: the head-neck equations are stiff and the fits need it.
"""

import jax as _jax

_jax.config.update("jax_enable_x64", True)

from neckjax.core import compile_cache as _compile_cache
from neckjax.core import deprecation as _deprecation

# before anything is compiled: JAX fixes its persistent cache at the first compilation
_compile_cache.enable()

from neckjax.core.version import __version__ as __version__

from neckjax.model.params import NeckParams as NeckParams
from neckjax.model.params import default_params as default_params
from neckjax.model.params import frontal as frontal
from neckjax.model.params import load_params as load_params
from neckjax.model.params import sagittal as sagittal
from neckjax.model.params import save_params as save_params
from neckjax.model.params import with_head_mass as with_head_mass
from neckjax.simulation.pulse import Pulse as Pulse
from neckjax.simulation.cases import builtin as builtin
from neckjax.io import read_pulse as read_pulse
from neckjax.simulation.simulate import Response as Response
from neckjax.simulation.simulate import simulate as simulate

# old module paths (neckjax.rating, neckjax.pulse, ...) still import, with a DeprecationWarning
_deprecation.install()
__getattr__ = _deprecation.package_getattr("neckjax")
