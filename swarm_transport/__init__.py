"""Everything that touches Zenoh: opening sessions, and the mailbox a process reads its messages from.

The pure protocol (keys, messages, settings) lives in ``swarm_proto`` and never imports zenoh.
"""
from swarm_transport.mailbox import Inbox, Mailbox
from swarm_transport.session import BLOCK, DROP, exit_process, open_session, zenoh_config

__all__ = ["BLOCK", "DROP", "Inbox", "Mailbox", "exit_process", "open_session", "zenoh_config"]
