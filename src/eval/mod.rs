//! Stage 2, evaluate: the forward pass M(θ, β) as pure kernels over slices.
