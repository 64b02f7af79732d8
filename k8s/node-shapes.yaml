# The node shapes the RayJob's groups are placed on (nodeSelector node.kubernetes.io/instance-type
# in rayjob-paper.yaml), the same EC2 types as cluster.yaml. tests/test_k8s.py computes each
# shape's allocatable CPU and memory from these figures and checks that a group's pod, with the
# node's DaemonSets beside it, fits one node. Using other shapes: change the nodeSelector, add
# the shape here, and let the test size the requests.
#
# vcpus, memory_gib: `aws ec2 describe-instance-types --instance-types TYPE`
#   (VCpuInfo.DefaultVCpus, MemoryInfo.SizeInMiB / 1024).
# max_pods: the EKS AMI's eni-max-pods.txt (VPC CNI without prefix delegation), which sets the
#   kubelet's --max-pods and with it the memory the kubelet reserves.
shapes:
  m7i.2xlarge: {vcpus: 8, memory_gib: 32, max_pods: 58}
  c7i.4xlarge: {vcpus: 16, memory_gib: 32, max_pods: 234}
  g5.2xlarge: {vcpus: 8, memory_gib: 32, max_pods: 58, gpus: 1}
# What a node gives its pods (the EKS AMI's bootstrap; GKE's and AKS's reserve at least as much
# CPU and less memory for nodes this size):
# - kube-reserved CPU: 6% of the first core, 1% of the second, 0.5% of the next two, 0.25% of
#   every core above four;
# - kube-reserved memory: 255 MiB + 11 MiB per pod the node may hold (max_pods);
# - the hard eviction threshold, memory.available < 100 MiB;
# - of the memory the instance has, the kernel keeps some for itself: the kubelet's capacity is
#   MemTotal, taken here as 95% of the nominal size (an upper bound on the kernel's share for
#   these sizes).
kernel_memory_fraction: 0.95
eviction_mib: 100
# The DaemonSets every node runs beside the Ray pod (aws-node 25m, kube-proxy 100m, the EBS CSI
# node plugin, a log shipper, the NVIDIA device plugin on GPU nodes): their requests together,
# with room to spare.
daemonsets: {cpu: 0.5, memory_gib: 1.0}
