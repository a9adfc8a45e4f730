"""The consensus math shared by every process (pure numpy, no transport): the random communication graphs and their
Metropolis weights (``graph``), one mixing step and the disagreement measure (``mixing``), and the parameter digest
of a ready report (``sketch``)."""
