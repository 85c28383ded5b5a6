"""One-pass evaluation (OPE) as in the paper: dataset layouts, curves and scores, parallel runs,
plots, the generated benchmark suites and the ``mtt-eval`` command. Torch-free, like the rest of
``mtt_runtime``; matplotlib only for the plots."""
