"""psr_interfaces: importable, fields as the contract fixes them, CDR round trip, pub/sub."""

from __future__ import annotations

import pytest
from psr_interfaces import msg, srv
from rclpy.serialization import deserialize_message, serialize_message

MESSAGE_FIELDS = {
    msg.RigSample: {'header', 'rig_stamp', 'seq', 'theta', 'q', 'gamma', 'gamma_dot', 'delta_e',
                    'delta_e_cmd', 'airspeed', 'status'},
    msg.TailplaneCommand: {'header', 'delta_e', 'source'},
    msg.ModelEstimate: {'header', 'theta', 'q', 'theta_ddot', 'cm', 'delta_e', 'theta_trim',
                        'amplitude_target', 'amplitude_from', 'omega', 'k', 'tau', 'phi',
                        'innovation_theta', 'innovation_q'},
    msg.BifurcationPoint: {'header', 'delta_e', 'theta', 'kind', 'direction'},
    msg.SweepStatus: {'header', 'state', 'delta_e', 'delta_e_target', 'direction', 'progress',
                      'run_id', 'dwell_index', 'doublet_index'},
}
SERVICE_FIELDS = {
    srv.StartSweep: ({'delta_e_start', 'delta_e_end', 'rate', 'settle_time', 'round_trip',
                      'dwell_delta_e'}, {'accepted', 'message', 'run_id'}),
    srv.FitDerivatives: ({'bag_path', 't_start', 't_end', 'rig_config', 'delay_min', 'delay_max'},
                         {'success', 'message', 'names', 'values', 'std_errors', 'delay',
                          'delay_std_error', 'cost', 'report_path'}),
    srv.BuildLimitCycleModel: ({'bag_paths', 'output_table', 'overwrite'}, {'success', 'message',
                                                               'table_path'}),
}


def filled(message_type: type) -> object:
    """An instance with a distinct non-default value in every field."""
    message = message_type()
    for index, (name, kind) in enumerate(message.get_fields_and_field_types().items(), start=1):
        if kind.startswith(('float', 'double')):
            setattr(message, name, index * 0.125)
        elif kind.startswith('int') or kind.startswith('uint') or kind == 'octet':
            setattr(message, name, index)
        elif kind == 'string':
            setattr(message, name, f'value{index}')
        elif kind == 'boolean':
            setattr(message, name, True)
        elif kind == 'sequence<string>':
            setattr(message, name, [f'a{index}', f'b{index}'])
        elif kind == 'sequence<double>':
            setattr(message, name, [index * 0.5, -index * 0.25])
        elif kind == 'std_msgs/Header':
            message.header.frame_id = 'rig'
            message.header.stamp.sec = 12
            message.header.stamp.nanosec = 345
    return message


@pytest.mark.parametrize('message_type', list(MESSAGE_FIELDS), ids=lambda t: t.__name__)
def test_message_fields_and_round_trip(message_type: type) -> None:
    assert set(message_type.get_fields_and_field_types()) == MESSAGE_FIELDS[message_type]
    original = filled(message_type)
    assert deserialize_message(serialize_message(original), message_type) == original


@pytest.mark.parametrize('service_type', list(SERVICE_FIELDS), ids=lambda t: t.__name__)
def test_service_fields_and_round_trip(service_type: type) -> None:
    request_fields, response_fields = SERVICE_FIELDS[service_type]
    for part, fields in ((service_type.Request, request_fields),
                         (service_type.Response, response_fields)):
        assert set(part.get_fields_and_field_types()) == fields
        original = filled(part)
        assert deserialize_message(serialize_message(original), part) == original


def test_constants() -> None:
    status_bits = [value for name, value in vars(msg.RigSample).items()
                   if name.startswith('STATUS_')]
    assert len(status_bits) >= 5
    assert len(set(status_bits)) == len(status_bits)
    assert all(bit & (bit - 1) == 0 for bit in status_bits), 'status constants are single bits'
    assert (msg.BifurcationPoint.FIXED_POINT, msg.BifurcationPoint.CYCLE_MAX,
            msg.BifurcationPoint.CYCLE_MIN) == (0, 1, 2)


def test_publish_and_receive_in_process(ros) -> None:
    received = ros.collect(msg.RigSample, '/psr/rig/sample')
    publisher = ros.probe.create_publisher(msg.RigSample, '/psr/rig/sample', 10)
    sample = filled(msg.RigSample)

    def publish_until_received() -> bool:
        publisher.publish(sample)
        return bool(received)

    assert ros.spin_until(publish_until_received, timeout=5.0)
    assert received[0] == sample
