"""Analysis of rigs and fits: metrics, coherence, probability, compression, PCA (the numbers;
the pages and figures are :mod:`blendrig.report`)."""
