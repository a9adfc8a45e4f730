"""Helpers of tests/integration/test_security.py and test_security_certs.py (hostile Zenoh peers, certificates)."""
