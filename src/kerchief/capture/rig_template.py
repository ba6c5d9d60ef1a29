"""The commented rig-file template ``kerchief rig init`` prints: the paper's rig as defaults.

The values are formatted from :class:`kerchief.capture.rig_fields.RigFields`' defaults, so the
template and the code cannot disagree (a test reads the template back).
"""

from __future__ import annotations

from kerchief.capture.rig import Rig
from kerchief.capture.rig_fields import star_area_m2


def rig_template() -> str:
    r = Rig()
    c, b, w, h, s = r.camera, r.can, r.wrist, r.handkerchief, r.segmentation
    return f'''# kerchief rig file (TOML). Units are in the names: _m metres, _deg degrees, _hz hertz.
# Check it with `kerchief rig check FILE`; use it with `kerchief record --rig FILE ...`
# (also live and import). Unknown fields are refused.
name = "{r.name}"

[camera]
model = "{c.model}"
serial = "{c.serial}"          # empty: the first camera attached
width = {c.width}              # colour stream, pixels
height = {c.height}
fps = {c.fps:g}
depth_units_m = {c.depth_units_m:g}   # metres per depth unit, set on the camera (and the twin)
exposure_us = {c.exposure_us:g}       # colour exposure set on the camera; 0: auto (the twin: 0 only)

[can]
interface = "{b.interface}"    # any python-can interface: socketcan, pcan, kvaser, ...
channel = "{b.channel}"
bitrate = {b.bitrate}             # given to python-can's Bus (socketcan sets it with `ip link`)
# Default protocol: ODrive CANSimple on these node ids plus kerchief's joint-encoder frame.
motor_nodes = [{b.motor_nodes[0]}, {b.motor_nodes[1]}]
encoder_frame_id = {b.encoder_frame_id:#x}
reference_frame_id = {b.reference_frame_id:#x}
# Your own motors or encoder board: a DBC (path relative to this file) and, for each role,
# the message and signal that carry it (roles: motor_cmd_1/2, joint_1/2 required;
# motor_pos_1/2, motor_vel_1/2, cmd_alpha, cmd_beta, ... optional), e.g.
#   dbc = "my_wrist.dbc"
#   [can.signals.joint_1]
#   message = "Encoders"
#   signal = "Angle_A"
#   scale = 1e-6          # to radians
dbc = "{b.dbc}"

[wrist]
d_m = {w.d_m:g}                    # distance between the two rolling-circle centres (D)
w_m = {w.w_m:g}                    # tendon tunnel width (w)
theta_deg = {w.theta_deg:g}            # tendon tunnel angle on the base (theta)
spool_radius_m = {w.spool_radius_m:g}          # motor spool radius
fingertip_offset_m = {w.fingertip_offset_m:g}      # fingertip beyond the end frame along its z axis
beta_max_deg = {w.beta_max_deg:g}         # joint limit of the bend
# the controller's limits (and the twin's: it runs the same controller). tendon_travel_m must
# be at most w sin(beta_max)/sqrt(2), so no command can bend the wrist past beta_max_deg.
tendon_travel_m = {w.tendon_travel_m:g}         # each tendon's travel from rest
motor_velocity_rev_s = {w.motor_velocity_rev_s:g}      # at most 32 (CANSimple's Vel_FF range)
motor_accel_rev_s2 = {w.motor_accel_rev_s2:g}
controller_hz = {w.controller_hz:g}           # control rate

[handkerchief]
shape = "{h.shape}"
tip_radius_m = {h.tip_radius_m:g}
# fully unfolded area, the unfolding ratio's denominator. Left out: the star's own area for
# tip_radius_m ({star_area_m2(h.tip_radius_m):.5f} m^2 here). Measure yours with
# `kerchief rig measure-cloth SESSION --frame N` and set it (not with --camera sim: the
# twin's cloth is the star of tip_radius_m).
# unfolded_area_m2 = 0.0693

[segmentation]
segmenter = "{s.segmenter}"     # classical (no weights) or sam2
prompt_box = "{s.prompt_box}"            # "x0,y0,x1,y1" around the cloth in the first frame
prompt_points = []          # ["x,y", ...] on the cloth
prompt_bg_points = []       # ["x,y", ...] not on the cloth
'''
