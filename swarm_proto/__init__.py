"""The wire protocol shared by every process: key expressions, messages, codec, validation, settings (pure: the
Zenoh side is ``swarm_transport``)."""
from swarm_proto import keys
from swarm_proto.messages import (Ack, Action, Control, Neighbours, Params, ProtocolError, Ready, Reject,
                                  RejectCounter, Step, decode, encode)

__all__ = ["keys", "Ack", "Action", "Control", "Neighbours", "Params", "ProtocolError", "Ready", "Reject",
           "RejectCounter", "Step", "decode", "encode"]
