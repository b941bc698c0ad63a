"""gpdap.calibration"""
