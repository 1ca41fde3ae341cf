"""The CRTK bridge: the dVRK's topics as data, their messages, transports (an in-process loopback,
ROS 2 as an extra) and `CrtkArm`, the arm protocol of `intervene` over a transport. It knows no
simulator and none of our other packages, so the same code talks to the served twin and to a real
dVRK."""
