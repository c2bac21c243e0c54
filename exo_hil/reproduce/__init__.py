"""Reproducing the paper's Examples 1–3 as HIL sessions (``exo-hil reproduce``).

- :mod:`.paper`: what the paper states (parameters, Table 2), as data;
- :mod:`.plan`: the run matrix (example × controller × drive variant);
- :mod:`.execute`: running the matrix, one full HIL session per run, in a process pool;
- :mod:`.metrics`: what is measured on each run beyond :func:`~exo_hil.report.analysis.analyze`;
- :mod:`.figures`: figures in the style of the paper's Figures 2–6;
- :mod:`.summary`: ``report.json`` and ``report.md``.
"""
