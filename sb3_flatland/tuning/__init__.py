"""Hyper-parameter studies with Optuna: search spaces, trial objectives and studies on an embedded or RDB storage."""
