"""Ground layer: atomic output files, shipped-resource lookup, the compile cache, equinox error
handling and the deprecation shims for old module paths. Imports nothing else from neckjax."""
