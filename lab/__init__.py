"""dvrk-twin's application layer: everything that ties the simulator (`twin`), the tasks
(`scenarios`), the policy, the monitor and the interventions together. Nothing imports `lab`.

    episode.py     the one episode loop: who drives (policy or expert), hooks that keep what
                   each caller needs
    defaults.py    default numbers: demonstrations, seed ranges, N = 19, alpha, task recipes
    settings.py    the settings several commands share (supervision, encoder), defined once:
                   the configs inherit them, the command line generates its options from them
    paths.py       default folders and the keys that name what is in them
    durations.py   the rough durations a build announces
    pool.py        process pools that keep results in order (cluster.py: Ray's; worker.py: the
                   state each worker holds)
    evaluate.py    `twin eval policy`
    operators.py   the scripted-expert hand-off operator
    sim.py         `twin sim`
    tables.py      result tables as markdown and CSV
    data/          recording demonstrations, datasets, feature caches
    rollouts/      stored study rollouts, the study setup, the progress model and the
                   normalisations, `twin calibrate`
    train/         training the policy and the monitor, and what `twin run` builds first
    closed_loop/   `twin run`: the supervised closed-loop episode and its run record; an episode
                   branched from a stored study rollout
    studies/       the offline and online studies, ablations, comparisons
    crtk/          `twin serve` (the twin as a dVRK over CRTK topics) and `twin watch` (the
                   monitor and supervisor beside any CRTK arm)
    cli/           the `twin` command line

A package imports only the packages before it in this order: data, rollouts, train, closed_loop,
then studies and crtk (neither imports the other), then cli; the modules import none of the
packages (the import-linter contracts of `pyproject.toml`, checked by `make lint`).
"""
