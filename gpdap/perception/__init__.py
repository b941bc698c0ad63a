"""gpdap.perception"""
