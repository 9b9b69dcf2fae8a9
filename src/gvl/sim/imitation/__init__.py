"""Close the loop: do an estimator's values make better policies?

The paper judges values by what they do downstream: behaviour cloning on the episodes a
value function calls successes, and advantage-weighted regression with its values. This
package runs that experiment on a `gvl sim generate --actions` set, where the simulator
knows which episodes succeeded and can judge the trained policies:

- `transitions`: the (state, action) pairs of a generated set, per frame;
- `selections`: all data, oracle-filtered, VOC-filtered, AWR-weighted, as frame weights;
- `sampler`: minibatches drawn with probability proportional to those weights;
- `bc`: a small behaviour-cloning policy (an MLP on state inputs) trained on a selection;
- `lerobot_policy`: LeRobot 0.7's own ACT / Diffusion Policy trained the same way (`--policy`);
- `rabc`: LeRobot's RA-BC weights of the run's score, as one more selection;
- `evaluate`: policies rolled out in Meta-World, success from the simulator;
- `experiment`: the resumable grid of (selection, seed) jobs and its results table.
"""
