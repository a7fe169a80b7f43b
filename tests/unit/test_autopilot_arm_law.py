"""The autopilot's half of "one joint law for the vehicle and the arm" (``autopilot.main.Autopilot``
with a fake arm link, no sockets): what goes out after a parameter change, and what the operator is
told of the arm's answers."""

from autopilot.config import AutopilotConfig
from autopilot.main import Autopilot
from autopilot.params import ParamStore
from uam_sitl.contracts.codec import ArmControlAck
from uam_sitl.contracts.instance import endpoints


class _FakeArmLink:
    def __init__(self) -> None:
        self.sent = []
        self.news = []
        self.acks = []
        self.control_matched = True

    def take_alive_news(self):
        news, self.news = self.news, []
        return news

    def take_acks(self):
        acks, self.acks = self.acks, []
        return acks

    def publish_control(self, ctl) -> bool:
        self.sent.append(ctl)
        return True


def _autopilot():
    ap = Autopilot(endpoints(0), AutopilotConfig(), ParamStore(), zenoh=False)
    ap.arm_link = _FakeArmLink()
    texts = []
    ap.statustext = lambda severity, text: texts.append((severity, text))
    return ap, ap.arm_link, texts


def test_the_law_goes_to_the_arm_when_it_appears_and_after_a_change_of_the_vehicle_s_law():
    ap, link, texts = _autopilot()
    ap.params.set("UAM_CTRL", 1)  # no arm controller yet: nothing sent, nothing awaited
    assert link.sent == [] and ap.vehicle.control_config.controller == "smc"
    link.news.append(True)
    ap.follow_arm()
    assert [(c.seq, c.controller, c.index) for c in link.sent] == [(1, "smc", 1)]
    ap.time_us = 1_230_000
    ap.params.set("PID_KP", 40.0)  # a gain of the joint law: sent at once, with the vehicle's values
    assert link.sent[-1].seq == 2 and link.sent[-1].pid[0] == 40.0 and link.sent[-1].time_us == 1_230_000
    ap.params.set("ATT_PID_KP", 250.0)  # the attitude loop's: not the arm's business
    ap.params.set("MIS_TAKEOFF_ALT", 3.0)
    assert len(link.sent) == 2
    assert texts == []


def test_refusals_and_missing_acks_are_warnings_and_telemetry_names_the_arm_s_law():
    ap, link, texts = _autopilot()
    link.news.append(True)
    ap.follow_arm()
    assert ap.snapshot().arm_law is None  # the arm has not answered yet
    link.acks.append(ArmControlAck(1, 20_000, True, "ismc", 0))
    ap.follow_arm()
    assert ap.snapshot().arm_law == 0 and texts == []
    ap.params.set("UAM_CTRL", 2)
    link.acks.append(ArmControlAck(2, 40_000, False, "ismc", 0, "UAM_CTRL 2 is not pid"))
    ap.follow_arm()
    assert texts == [(4, "arm refused law (keeps ismc): UAM_CTRL 2 is not pid")]
    ap.params.set("UAM_CTRL", 0)
    ap.time_us += 1_000_000
    ap.follow_arm()
    assert texts[-1] == (4, "arm did not ack law ismc (seq 3)")
