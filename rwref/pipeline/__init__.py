"""The end-to-end ``rwref pipeline`` command: the stage schedule and its runner.

    cli.py       ``rwref pipeline``: the stages (data -> ... -> tables), their commands,
                 ``.done`` markers, resuming, ``--from`` / ``--until``, one ``rwref``
                 process per stage
    schedule.py  which stage needs which, and the thread plan that runs independent
                 stages side by side (``--jobs``)
"""
