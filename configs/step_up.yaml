# A controller for the blind 4 cm step up at 4.09 km/h (`configs/terrain/step_up.yaml`): the paper's
# parameters (`configs/paper.yaml`) with a softer vertical Holding and Compliance and wider height
# clamps. The best of `bhr6p sweep sweeps/step_up_clamps_cpu.yaml`, rounded; measured in
# benchmarks/RESULTS.md ("The step up with wider clamps", "Where the step down came under a foot").
# On the whole Fig. 10 course 9 of 32 fresh worlds fall; uphill slopes of 2.5 deg and more, and a
# foot landing across a down edge (both on the Table II course), still make it fall.
#
#   bhr6p rollout --config configs/step_up.yaml --terrain step_up --batch 16 --seconds 8
gait:
  speed_kmh: 4.09
controller:
  holding.z.q: [50, 7.9e+8, 1]      # 5.0e9 in paper.yaml: a softer swing leg on an early touchdown
  compliance.z.q: [16, 5.8e+9, 1]   # [1.6, 2.5e9, 0.1] in paper.yaml
  holding.clamp_z_m: 0.056          # 0.02: the swing leg can give way by more than the step
  compliance.clamp_z_m: 0.066       # 0.02
  clamp.z_m: 0.078                  # 0.04 on the summed adjustment
