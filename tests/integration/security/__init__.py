"""Helpers of tests/integration/test_security.py (hostile Zenoh peers)."""
