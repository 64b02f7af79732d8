"""Validate an analysis's selections on a Ray cluster, as a Ray job::

    ray job submit --address http://HEAD:8265 --working-dir . -- \
        python jobs/validate.py /mnt/shared/paper-analysis --out /mnt/shared/paper-validation

Same arguments as ``shaprl validate``, attached to the cluster the job runs on. ``--out`` must be
a file system every node mounts (trials write their rows there, the driver its report); a cloud
URI is not supported here. The driver also reads the analysed dataset (the one ``summary.json``
names, or ``--dataset``) for the best measured configurations, the study's space and its engines.
Resubmitting on the same ``--out`` trains only what is missing; the job fails (exit 1) while
planned trials have no row, and its report then holds no verdict.
"""

from __future__ import annotations

import sys

from shaprl_ray.cli import job_main

if __name__ == "__main__":
    sys.exit(job_main("validate", sys.argv[1:]))
