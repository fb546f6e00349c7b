"""The sitl package's one error hierarchy. Only `sitl.cli` turns these into messages and exit codes."""


class SitlError(Exception):
    """Base of every error the simulator raises on purpose."""


class ScenarioError(SitlError):
    """A yard, scenario, plan or pose given by the user is unusable (exit 2)."""


class RenderError(SitlError):
    """A frame or video cannot be rendered or written."""


class StreamError(SitlError):
    """The live camera stream cannot be served."""


class SimulationError(SitlError):
    """The simulated vehicle cannot start or run (for example, a port already in use)."""


class DemoError(SitlError):
    """A step of the end-to-end demo failed; the message names the step."""
