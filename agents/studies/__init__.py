"""Many runs, aggregated: the multi-seed study, its trials, the rliable statistics and the study's
outputs, the zero-shot transfer study.

| module | role |
|---|---|
| :mod:`agents.studies.study` | the multi-seed study (``python -m agents.study``), aggregated with |
| | rliable |
| :mod:`agents.studies.trials` | one trial of a study (train, then evaluate); the sequential |
| | backend |
| :mod:`agents.studies.aggregate` | the study's statistics with rliable: IQM, bootstrap CIs, |
| | P(improvement), time to beat |
| :mod:`agents.studies.study_report` | the study's outputs: study.md, study.json and the figures |
| :mod:`agents.studies.transfer` | zero-shot transfer of the per-rod policy |
| | (``python -m agents.transfer``) |
"""
