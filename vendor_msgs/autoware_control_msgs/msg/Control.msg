# A lateral and a longitudinal command for one control period.
# stamp: when the command was made; control_time: when it should be reached (optional).
builtin_interfaces/Time stamp
builtin_interfaces/Time control_time
Lateral lateral
Longitudinal longitudinal
