"""Study scripts: configurations in, result files, tables and figures out.

Every command resumes an interrupted run (``--fresh`` starts over), runs on a local
process pool (``--workers``) or on Ray (``--backend ray [--address ...]``) with identical
rows, and writes ``results/<name>/`` with a README naming the command:

- ``python -m studies.compare [--full]`` — the main table (:mod:`studies.compare`);
- ``python -m studies.calibration`` — certificate against empirical safety;
- ``python -m studies.robustness`` — sensor noise, current, model mismatch, density;
- ``python -m studies.ablations [--train-missing]`` — reward trade-off, stages, delta, alpha0;
- ``python -m studies.cartpole`` — the CAC paper's CartPole experiment;
- ``python -m studies.figures`` — every figure again, from the result files alone;
- ``python -m studies.runner STUDY.toml`` — any study file (:mod:`studies.spec`).
"""
