"""The ``udp`` transport: one JSON datagram per command to host:port."""
from __future__ import annotations

import json
import socket
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from ergoframe.errors import TransportError
from ergoframe.interfaces import Transport


class UdpTransport(Transport):
    """Sends each command as a UTF-8 JSON datagram, paced at the control rate."""

    name = "udp"
    realtime = True

    class Params(BaseModel):
        model_config = ConfigDict(extra="forbid")
        host: str = Field("127.0.0.1", min_length=1, description="receiver host name or address")
        port: int = Field(5005, ge=1, le=65535, description="receiver UDP port")
        realtime: bool = True

    def open(self, names, rate, run_dir=None):
        super().open(names, rate, run_dir)
        p = self.params
        try:
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            # connect() lets a refused port surface as an error on a later send.
            self.sock.connect((p.host, p.port))
        except OSError as exc:
            raise TransportError(f"udp transport: cannot reach {p.host}:{p.port} ({exc.strerror or exc})") from None
        self.count = 0

    def send(self, message: dict[str, Any]) -> None:
        data = json.dumps(message, separators=(",", ":")).encode()
        try:
            self.sock.send(data)
        except OSError as exc:
            raise TransportError(f"udp transport: sending to {self.params.host}:{self.params.port} failed "
                                 f"({exc.strerror or exc})") from None
        self.count += 1

    def close(self) -> None:
        sock = getattr(self, "sock", None)
        if sock is not None:
            sock.close()
            self.sock = None

    def summary(self):
        return {"name": self.name, "host": self.params.host, "port": self.params.port,
                "messages": getattr(self, "count", 0)}
