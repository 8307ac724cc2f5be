"""The library of feature algorithms (the paper's Section 7): one per kind of target feature,
each with the support algorithms' contract (status, pose, covariance), in their own registry
(``interface.FEATURE_ALGORITHMS``). Built in: ``ring`` (``paf_ring``), ``nozzle``
(``nozzle``) and ``boom`` (``boom``)."""
