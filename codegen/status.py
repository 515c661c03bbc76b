"""The controller's status codes and diagnostics counters: one table, read by the C templates
(NAME_status_str, macros), the manifest and the Python side (ctypes loader, reference
controllers). Plain data, no dependencies.

0 is ok; a positive code is a warning (the torque is computed as usual and the HAL decides);
a negative code is an error: tau is all zeros (the safe value) and the estimates, the force
integral and the trajectory clock are unchanged."""
from __future__ import annotations

STATUS = {  # code -> (macro suffix, message)
    0: ("OK", "ok"),
    1: ("CONTACT_LOST", "the measured force stayed below limits.contact_min for "
                        "limits.contact_samples samples: no contact (tau still computed)"),
    -1: ("ERR_NULL", "a required pointer argument is NULL"),
    -2: ("ERR_NOT_INIT", "the state was not initialised with init"),
    -3: ("ERR_NONFINITE_INPUT", "an input (q, dq, force, ref or theta0) is not finite"),
    -4: ("ERR_CONSTRAINT", "|phi(q)| exceeds controller.phi_tol: the contact point is off the "
                           "surface"),
    -5: ("ERR_PHI1_SINGULAR", "the smallest singular value of Phi1 is below "
                              "controller.phi1_min_sv: ill-conditioned partition"),
    -6: ("ERR_END_OF_TABLE", "the embedded trajectory / regressor table has no further sample"),
    -7: ("ERR_NONFINITE_OUTPUT", "the computed torque or estimate is not finite"),
    -8: ("ERR_CASADI", "the CasADi function failed or its work sizes differ from the header"),
    -9: ("ERR_NONPHYSICAL", "an estimate given to init or set_theta is not a physical body "
                            "(a link's pseudo-inertia is not positive definite above its mass "
                            "floor, in physical adaptation)"),
    -10: ("ERR_IMPLAUSIBLE_VELOCITY", "a joint velocity is above limits.velocity_factor x its "
                                      "URDF limit: sample rejected"),
    -11: ("ERR_IMPLAUSIBLE_JUMP", "q moved more since the last accepted sample than the "
                                  "velocity limits allow: sample rejected"),
    -12: ("ERR_IMPLAUSIBLE_FORCE", "a measured force is above limits.force_max: sample "
                                   "rejected"),
    -13: ("ERR_STALE_SENSOR", "q stayed bit-identical for limits.stale_samples samples while "
                              "the reference moved: the joint sensors are frozen"),
}
REJECTED = (-10, -11, -12)      # the plausibility checks (counted in the diagnostics)

# NAME_diagnostics: counters since init, in this order
DIAGNOSTICS = (
    ("steps", "accepted steps"),
    ("saturated", "steps with a torque saturated at limits.effort"),
    ("rejected", "samples rejected by the plausibility checks"),
    ("theta_clamped", "link updates shortened to limits.theta_step"),
    ("refused", "link updates refused by the physical certificate"),
    ("z_clamped", "steps with the force integral clamped"),
    ("contact_lost", "steps that returned CONTACT_LOST"),
)
