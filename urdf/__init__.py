"""Robot and object models of dvrk-twin (data only): `dvrk_psm/psm.urdf` and its README."""
