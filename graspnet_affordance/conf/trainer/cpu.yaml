# Everything on the CPU, even where torch finds a CUDA device.
accelerator: cpu
devices: 1
precision: null
