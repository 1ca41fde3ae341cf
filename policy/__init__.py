"""DINOv2-ACT: lerobot's ACT with the shared DINOv2 encoder as its backbone (the policy issue)."""
