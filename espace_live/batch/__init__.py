"""Batch restyle of a video library (DESIGN §3.8): many files, one or many machines.

    plan.py     inputs → files (paths, globs, folders), output names, identities, segments
    state.py    OUT_DIR/batch.json, written atomically, and the resume rule
    work.py     what a worker runs: one file or one segment through the ordinary pipeline
    join.py     segments → one output, frame-exact, with the input's audio carried once
    engines.py  where tasks run: a local process pool, or a Dask cluster
    runner.py   the batch itself: plan, skip what is done, run, join, record, summarise
"""
