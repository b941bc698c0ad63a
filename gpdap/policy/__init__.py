"""gpdap.policy"""
