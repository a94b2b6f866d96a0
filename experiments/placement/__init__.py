"""Where to mount the stations: `lhtwin place PROBLEM --out DIR` (docs/placement.md).

problem.py   the placement problem file (TOML) and its loader
layout.py    search parameters <-> station poses under the mounting constraints; the guideline
objective.py one layout's coverage and CRLB precision over the motions' samples, in batch
search.py    CMA-ES or differential evolution over layouts, fanned out through Dask
report.py    the output folder: stations.toml, placement.json, figures, the rerun recording
"""
