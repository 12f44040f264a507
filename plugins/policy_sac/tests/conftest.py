"""One intra-op thread: these tests run tiny networks on shared CPUs, where more threads only add contention."""

import torch

torch.set_num_threads(1)
