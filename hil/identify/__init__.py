"""Identification from a recorded run (`hil identify`), plain and bus-free.

- `lti`: a continuous-time transfer function simulated exactly on the log's own stamps;
- `tf`: B(s)/A(s) fitted by output error (as MATLAB's tfest, as the FIXEWB paper built G(s));
- `targets`, `physical`: a plant's declared parameters fitted by re-simulating it on the logged commands;
- `signals`, `logs`: what is read from a log (`MSG.SIGNAL` by DBC name), checked;
- `fitting`: the fit figure (NRMSE %), standard errors, the error of a fit that does not converge;
- `profile_out`: the fitted values into a profile.
"""
