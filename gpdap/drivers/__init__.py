"""gpdap.drivers"""
