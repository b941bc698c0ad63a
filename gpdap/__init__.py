"""gpdap: grasp-pose-driven active perception on a real AgileX PiPER, and on its MuJoCo mock."""
__version__ = "0.1.0"
