"""Test-wide settings: headless CPU rendering with a private shader cache."""
import os
import tempfile

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("MESA_SHADER_CACHE_DIR", tempfile.mkdtemp(prefix="gpdap-mesa-"))
