"""VISTA core library: pure, typed, no Prefect or Ray imports.

Data flow: raw episodes (:mod:`vista_core.formats`) -> canonical :class:`~vista_core.episode.Episode`
-> completeness pre-check (:mod:`vista_core.precheck`) -> replay scoring -> catalog -> export
-> UMI-VQA -> training -> checkpoints -> deployment.
"""

__version__ = "0.1.0"
