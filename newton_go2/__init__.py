"""newton-go2: a GPU-parallel multi-task quadruped-locomotion benchmark (Unitree Go2) on Newton + Warp."""

import warp as _wp

# Keep Warp's start-up banner and module-load lines out of CLI output and logs.
_wp.config.quiet = True
if _wp.config.log_level <= _wp.LOG_INFO:
    _wp.config.log_level = _wp.LOG_WARNING

__version__ = "0.1.0"
