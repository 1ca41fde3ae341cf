"""dvrk-twin's application layer: everything that ties the simulator (`twin`), the tasks
(`scenarios`), the policy, the monitor and the interventions together. Nothing imports `lab`.

    episode.py     the one episode loop: who drives (policy or expert), hooks that keep what
                   each caller needs
    defaults.py    default numbers: demonstrations, seed ranges, N = 19, alpha, task recipes
    paths.py       default folders and the keys that name what is in them
    durations.py   the rough durations a build announces
    pool.py        process pools that keep results in order
    data/          recording demonstrations, datasets, feature caches
    train/         training the policy and the monitor, and what `twin run` builds first
    evaluate.py    `twin eval policy`
    studies/       study rollouts, calibration, the offline and online studies, ablations
    run/           `twin run`: the supervised episode and its run record; an episode branched
                   from a stored study rollout
    hardware/      `twin serve` (the twin as a dVRK over CRTK topics) and `twin watch` (the
                   monitor and supervisor beside any CRTK arm)
    operators.py   the scripted-expert hand-off operator
    sim.py         `twin sim`
    tables.py      result tables as markdown and CSV
    cli/           the `twin` command line
"""
