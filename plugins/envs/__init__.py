"""Environment plugins; each subpackage registers itself through its own entry point."""
