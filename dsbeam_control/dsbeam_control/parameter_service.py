"""rclpy's parameter services, answering every request with a result and a reason.

rclpy builds a ``Parameter`` from each message before it sets anything: a type id that is no
``ParameterType`` raises there, and the reply (filled by the node's callback guard) carries no
result at all. Here every parameter of a request gets its own result: one with an unknown type
id is refused naming the id and the allowed ones, and a node's on-set callback that fails is a
refusal with the reason, never a reply without results.
"""

from rcl_interfaces.msg import SetParametersResult
from rclpy.exceptions import ParameterNotDeclaredException
from rclpy.parameter import Parameter
from rclpy.parameter_service import ParameterService

ALLOWED_TYPES = ', '.join('%d (%s)' % (t.value, t.name.lower()) for t in Parameter.Type
                          if t is not Parameter.Type.NOT_SET)


def parameter_from_msg(msg):
    """``(Parameter, None)`` from an rcl_interfaces/Parameter, or ``(None, refusal)``."""
    try:
        return Parameter.from_parameter_msg(msg), None
    except ValueError:
        return None, SetParametersResult(
            successful=False, reason='parameter %s: type id %d is not a parameter type; allowed: '
            '%s' % (msg.name, msg.value.type, ALLOWED_TYPES))


def _set(node, parameters):
    """set_parameters_atomically, a refusal with the reason where it raises."""
    try:
        return node.set_parameters_atomically(parameters)
    except ParameterNotDeclaredException as exc:
        return SetParametersResult(successful=False, reason=str(exc))
    except Exception as exc:  # noqa: BLE001 - an on-set callback failed: refuse, say why
        return SetParametersResult(successful=False, reason='internal error (%s: %s); the '
                                   'parameter keeps its value' % (type(exc).__name__, exc))


class CheckedParameterService(ParameterService):
    """ParameterService whose set requests always answer one result per parameter."""

    def _set_parameters_callback(self, request, response):
        node = self._get_node()
        for msg in request.parameters:
            parameter, refusal = parameter_from_msg(msg)
            response.results.append(refusal if refusal is not None else _set(node, [parameter]))
        return response

    def _set_parameters_atomically_callback(self, request, response):
        node = self._get_node()
        parameters = []
        for msg in request.parameters:
            parameter, refusal = parameter_from_msg(msg)
            if refusal is not None:
                refusal.reason += ' (nothing of this request was set)'
                response.result = refusal
                return response
            parameters.append(parameter)
        response.result = _set(node, parameters)
        return response
