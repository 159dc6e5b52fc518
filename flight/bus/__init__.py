"""Position sharing between drones over MQTT (see docs/mqtt.md).

One abstract :class:`StateBus`, one module per backend: :class:`MqttStateBus` on a real broker,
:class:`VirtualStateBus` on an in-process :class:`VirtualBus` for unit tests.
"""

from flight._wire import MAX_PAYLOAD_BYTES, WIRE_VERSION, DropReason, WireError
from flight.bus._base import BrokerUnavailable, BusError, StateBus
from flight.bus._camera import MeasurementStats, MeasurementTable, publish_measurements
from flight.bus._config import BrokerConfig, BrokerConfigError
from flight.bus._mqtt import MqttStateBus
from flight.bus._peers import BusStats
from flight.bus._virtual import VirtualBus, VirtualStateBus

__all__ = [
    "MAX_PAYLOAD_BYTES",
    "WIRE_VERSION",
    "BrokerConfig",
    "BrokerConfigError",
    "BrokerUnavailable",
    "BusError",
    "BusStats",
    "DropReason",
    "MeasurementStats",
    "MeasurementTable",
    "MqttStateBus",
    "StateBus",
    "VirtualBus",
    "VirtualStateBus",
    "WireError",
    "publish_measurements",
]
