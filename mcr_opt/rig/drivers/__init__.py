"""Lab instrument drivers, one protocol class a file, each registered by its name
(docs/rig.md, "Supply drivers"): ``kepco-bop``, ``tdk-genesys`` (supplies), ``relay-v1``
(polarity relay), ``lakeshore-f71``, ``lakeshore-475`` (teslameters). The generic
``scpi`` supply lives with the other base protocols in :mod:`mcr_opt.rig.protocols`.
"""

from . import kepco_bop, lakeshore_475, lakeshore_f71, relay_v1, tdk_genesys  # noqa: F401 - registers them
