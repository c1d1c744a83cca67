"""The paper's studies and the tools around them: the study definitions
(:mod:`gcs.studies.paper`), their files and cache (:mod:`gcs.studies.files`), the
results page, the tuner, the scale teams, and where the runs execute (:mod:`gcs.studies.sweep`,
:mod:`gcs.studies.executors`).

Uses the numerical core and :mod:`gcs.sim`; only the command line uses it.
"""
