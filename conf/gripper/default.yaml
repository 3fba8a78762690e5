# The gripper (effgrasp.gripper.Gripper; fields in metres): what the detector, effgrasp-predict, effgrasp-eval
# sgt=true and the simulated trials read. This one is effgrasp-synth's simulated gripper; robotiq_2f85 and
# franka_hand describe two real ones, or write your own (gripper=... on the command line, or a file here).
# Geometry:
max_opening: 0.085        # largest distance between the fingers' inner faces
finger_width: 0.02        # finger size along the jaw (across the closing line)
finger_thickness: 0.01    # finger size along the closing line
finger_length: 0.05       # fingertip to palm
finger_depth: 0.02        # how far below the surface seen at the grasp centre the fingertips go
min_height: 0.004         # how far above the support beside the object the fingertips stop
# The command (docs/results/grasp-execution.md chose these): the pre-grasp opening is at least the predicted
# opening x opening_scale + opening_margin and the object's run along the closing line + 2 clearance (read in
# the depth map), widened until both fingers' footprints are free down to their depth; plan: false skips the
# depth map (the rectangle's centre, the scaled opening).
opening_scale: 1.5
opening_margin: 0.005
clearance: 0.005
tolerance: 0.002          # a surface this much nearer than the fingertips still counts as free (depth noise)
recentre: true            # centre the fingers on the object run (false: on the rectangle's centre)
# put the first of the top-k whose fingers reach their depth first: more simulated lifts, but it lowered the
# rectangle top-1 of real images (docs/results/grasp-execution.md), so it is an option
reorder: false
plan: true
