"""shaprl-ray: sim-to-sim transfer of RL configurations between MuJoCo and PyBullet, at scale.

Data flows one way: search space -> plan -> trial -> dataset -> surrogate -> explanation ->
selection and report. The package is layered the same way, and a module imports only from its
own layer or the layers before it (``tests/test_layers.py`` checks it)::

    vocab, errors, common     the vocabulary and helpers every layer shares
    tasks                     each task's declaration, which the vocabulary and the engines read
    envs                      the tasks in MuJoCo and their PyBullet twins
    study                     study files, Table 1 as Ray Tune domains, the plan
    store                     the results schema, a study's output folder, importers
    training                  one trial, the Ray Tune sweep, S(theta)
    analysis                  targets, surrogates, SHAP, selections, summary.json
    report                    report.html and its figures, from an analysis folder
    validation, demo, watch   what joins training and analysis; filming a saved policy
    api                       the Python API for notebooks: a dataset, an analysis, its summary
    cli                       the command line
"""

__version__ = "0.2.0"
