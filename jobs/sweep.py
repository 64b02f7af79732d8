"""Run a study on a Ray cluster, as a Ray job::

    ray job submit --address http://HEAD:8265 --working-dir . -- \
        python jobs/sweep.py --study paper --out s3://bucket/paper

Same flags as ``shaprl sweep`` (it is that command, attached to the cluster the job runs on, with
progress as log lines in the job's logs). ``--out`` must be storage that every node sees: a cloud
URI or a shared file system (cluster.yaml mounts one at /mnt/shared). The sweep checks that
before it trains (every node must read back a marker the driver wrote there) and refuses a
relative path (it would land in Ray's temporary copy of the working dir). Resubmitting the job on
the same ``--out`` resumes the study; a second job on it while the first runs is refused.
"""

from __future__ import annotations

import sys

from shaprl_ray.cli import job_main

if __name__ == "__main__":
    sys.exit(job_main("sweep", sys.argv[1:]))
