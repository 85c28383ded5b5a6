"""Real imagery for training and evaluation (numpy, OpenCV and click only; no torch).

``packages`` (which Debian packages, which files), ``licenses`` (a file's licence from its
package's copyright file), ``fetch`` (download, extract, ``make data``), ``manifest`` (the data
manifest), ``split`` (train / val / test by source file), ``library`` (one split's files,
decoded and cached), ``compose`` (sequences with exact ground truth), ``stills`` (still-image
pairs), ``training`` (random clips and pairs from the train split), ``suites`` (``real-val``,
``real``), ``cli`` (``mtt-data``). ``docs/real-data.md`` says what was fetched.
"""
