"""RGB-D scan simulator: furnished rooms, a noisy depth camera, TSDF fusion, ground truth, crops.

Entry point: `synth.scans.simulate.run_scans` (`cadret synth scans`). Modules: `room` (layout),
`sensor` (camera, rasteriser, noise, trajectory), `fusion` (TSDF + marching cubes), `sources`
(fresh procedural objects, altered database models), `annotate` (ground-truth similarity),
`crops` (occupancy + observed mask), `detector` (detector-like boxes), `scene` (one scene),
`simulate` (the driver), `repredict` (predicted-box crops of an existing folder), `presets`,
`output` (JSON writer, staged output folder), `realism` (the sim-to-real report, `cadret synth
realism`, and pictures), `domain_classifier` (its real-vs-simulated AUC). Every file
of the real formats is written through `readers`.
"""
