"""neckjax: a differentiable JAX simulator of the head and cervical spine in car crashes.

SI units inside (m, kg, s, rad, N, N·m); degrees only inside the Camacho exponent.

What ``import neckjax`` changes in your process (all before anything is compiled):

* **float64**: ``jax.config.update("jax_enable_x64", True)``, for every JAX user in the process.
  The head-neck equations are stiff and the fits difference ODE solutions, so neckjax is tested in
  float64 only. ``NECKJAX_NO_X64=1`` leaves JAX's setting alone (your process then decides; neckjax
  results in float32 are not supported).
* **persistent compilation cache**: JAX's cache is pointed at ``$XDG_CACHE_HOME/neckjax/jax``
  (``~/.cache/neckjax/jax``), so a second process loads the compiled solver instead of compiling
  it again (:mod:`neckjax.core.compile_cache`). ``NECKJAX_COMPILE_CACHE=DIR`` moves it,
  ``NECKJAX_COMPILE_CACHE=0`` (or ``NECKJAX_NO_COMPILE_CACHE=1``) leaves JAX's cache settings alone.
* **old module paths**: an import hook on ``sys.meta_path`` that serves ``neckjax.rating``,
  ``neckjax.pulse``, ... from their new places with a DeprecationWarning
  (:mod:`neckjax.core.deprecation`); it answers only for ``neckjax.*`` names.
"""

import os as _os

import jax as _jax

if _os.environ.get("NECKJAX_NO_X64", "").strip() in ("", "0"):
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
