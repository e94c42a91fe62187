"""Pure geometry over arrays and batched (B, N, 3) tensors: validation, kNN, frames, jets."""
