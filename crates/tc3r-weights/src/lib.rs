//! Checkpoint files: memory-mapped safetensors, torch .pth zips, key mapping, LoRA plan and config inference.
