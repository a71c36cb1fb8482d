"""Inference: fitting settlement profiles to measured records and finding them in long ones.

``experiment`` (a record and its forward model), ``profiles`` (what is fitted),
``noise`` (the residual's covariance), ``solvers`` (the optimisers), ``covariance``
(the fitted parameters' uncertainty), ``fitting`` (``fit``, which puts them
together). The public names are re-exported from ``jaxtrack``.
"""
