# Where the stages compute: CUDA when torch finds a device, else the CPU (trainer=cpu forces the CPU).
# precision: null keeps each stage's own dtype (EM float64, the alignment search float32).
accelerator: auto
devices: 1
precision: null
