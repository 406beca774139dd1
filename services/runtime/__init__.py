"""The runtime every footpath service builds on: config, Zenoh session, typed pub/sub,
liveliness, the stack clock, timers, diagnostics and clean shutdown (see `node.Node`)."""

from services.runtime.config import ConfigError, RuntimeConfig, load_config
from services.runtime.node import Node, Publisher, RequestError, Subscription
from services.runtime.service import service_main

__all__ = [
    "ConfigError",
    "Node",
    "Publisher",
    "RequestError",
    "RuntimeConfig",
    "Subscription",
    "load_config",
    "service_main",
]
