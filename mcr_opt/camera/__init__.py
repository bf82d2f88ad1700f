"""The rig's top-view camera (docs/camera.md): calibration (:mod:`.calibrate`), the
camera model and CAMERA.toml (:mod:`.model`), the centerline from a frame (:mod:`.track`),
a synthetic camera for tests and rehearsal (:mod:`.render`), the Fig. 8 metric of a run
from its frames (:mod:`.measure`), and the ``camera`` tracker of the closed loop
(:mod:`mcr_opt.rig.camera_tracker`)."""
