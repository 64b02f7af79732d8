# The paper study (9,600 trials) as a KubeRay RayJob: KubeRay makes a Ray cluster for the job,
# submits jobs/sweep.py to it, and deletes the cluster when the job ends. See k8s/README.md.
#
#   kubectl apply -f k8s/rayjob-paper.yaml
#   kubectl get rayjob shaprl-paper -w
#   kubectl logs -f -l job-name=shaprl-paper   # or the head pod's ray-job-submitter container
#
# Checked offline against KubeRay's RayJob schema (tests/test_k8s.py, tests/data/kuberay/).
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: shaprl-paper
  labels:
    app.kubernetes.io/name: shaprl-ray
    app.kubernetes.io/component: sweep
spec:
  # The image's own checkout (its WORKDIR) holds jobs/ at the image's commit: code and locked
  # dependencies come together. Rows, models and Tune's state go to S3: pods have no shared disk.
  entrypoint: python /home/shaprl/shaprl-ray/jobs/sweep.py --study paper --out s3://shaprl-results/paper
  # The submitter runs beside the Ray head in its pod: no submitter pod to schedule or evict.
  submissionMode: SidecarMode
  # A lost head or driver fails the job; KubeRay then makes a fresh cluster and submits again,
  # which resumes from S3 (the stored plan, the rows there, the dead driver's lease taken over).
  backoffLimit: 3
  activeDeadlineSeconds: 259200  # 3 days
  shutdownAfterJobFinishes: true
  ttlSecondsAfterFinished: 600
  rayClusterSpec:
    rayVersion: "2.61.0"  # the image's Ray; 2.53 and later are probed over HTTP (the image has no wget)
    enableInTreeAutoscaling: true
    autoscalerOptions:
      idleTimeoutSeconds: 300  # as cluster.yaml's idle_timeout_minutes
    headGroupSpec:
      # No CPUs for trials, as in cluster.yaml: the head runs the GCS, the autoscaler and the
      # Tune driver of 9,600 trials.
      rayStartParams:
        num-cpus: "0"
      template:
        spec:
          # Bound (IRSA, workload identity) to a role that may write s3://shaprl-results/paper.
          serviceAccountName: shaprl-s3
          # One head per m7i.2xlarge (8 vCPUs, 32 GiB): the requests below are what such a node
          # can give a pod beside its DaemonSets (k8s/node-shapes.yaml; tests/test_k8s.py).
          nodeSelector: {node.kubernetes.io/instance-type: m7i.2xlarge}
          containers:
            - name: ray-head
              image: ghcr.io/shaprl/shaprl-ray:git-30848c109e4b
              env:  # recorded in every row (the `image` column)
                - {name: SHAPRL_IMAGE, value: ghcr.io/shaprl/shaprl-ray:git-30848c109e4b}
              resources:
                requests: {cpu: "7", memory: 28Gi}
                limits: {cpu: "7", memory: 28Gi}
              ports:
                - {containerPort: 6379, name: gcs-server}
                - {containerPort: 8265, name: dashboard}
    workerGroupSpecs:
      # Scaled by KubeRay's autoscaler (enableInTreeAutoscaling above) from 0 to maxReplicas with
      # the trials waiting; a node autoscaler (Karpenter, the cluster autoscaler) must then add
      # the nodes these pods ask for.
      - groupName: cpu
        minReplicas: 0
        maxReplicas: 20  # 20 x 15 = 300 trials at once
        rayStartParams:
          num-cpus: "15"
        template:
          spec:
            serviceAccountName: shaprl-s3  # trials write their own rows
            # Time for a drain (a spot notice) to reach Ray, which then does not count the loss.
            terminationGracePeriodSeconds: 120
            # One worker per c7i.4xlarge (16 vCPUs, 32 GiB): 15 trials, the 16th vCPU and some
            # memory left to the kubelet and the DaemonSets.
            nodeSelector: {node.kubernetes.io/instance-type: c7i.4xlarge}
            containers:
              - name: ray-worker
                image: ghcr.io/shaprl/shaprl-ray:git-30848c109e4b
                env:
                  - {name: SHAPRL_IMAGE, value: ghcr.io/shaprl/shaprl-ray:git-30848c109e4b}
                resources:
                  requests: {cpu: "15", memory: 26Gi}
                  limits: {cpu: "15", memory: 26Gi}
      - groupName: gpu  # for studies with resources.gpu > 0; the paper study never scales it up
        minReplicas: 0
        maxReplicas: 4
        rayStartParams:
          num-cpus: "7"
        template:
          spec:
            serviceAccountName: shaprl-s3
            terminationGracePeriodSeconds: 120
            nodeSelector: {node.kubernetes.io/instance-type: g5.2xlarge}  # 8 vCPUs, 32 GiB, one A10G
            containers:
              - name: ray-worker
                image: ghcr.io/shaprl/shaprl-ray:git-30848c109e4b-cu126
                env:
                  - {name: SHAPRL_IMAGE, value: ghcr.io/shaprl/shaprl-ray:git-30848c109e4b-cu126}
                resources:
                  requests: {cpu: "7", memory: 28Gi, nvidia.com/gpu: "1"}
                  limits: {cpu: "7", memory: 28Gi, nvidia.com/gpu: "1"}
