# encoder=state: oracle slots from ground truth (object position + one-hot shape/size/color blocks, EE as agent).
# Layout: [background, agent, objects...], blocks [position | shape | size | color], position_blocks=(0,).
_target_: blockrl.encoders.state.StateEncoder
num_objects: ${oc.select:env.num_objects,1}
position_dims: 3
position_scale: 4.0          # metres -> about [-1, 1] on the 0.5 x 0.6 m table
position_center: [0.0, 0.0, 0.0]
block_dim: null              # null: the widest block (15 colors)
goal_ee_pos: [-0.2228, 0.0, 0.4837]  # agent in the goal slots: the parked robot's EE of the env's goal renders
table_height: 0.0            # table top is z = 0 in FrankaPushEnv; used for goal heights only when object_pos is not given
identity: index              # non-position blocks: index (object i's one-hot tag, constant), factors (one-hot
                             # attributes), none (zeros); see blockrl/encoders/state.py for why index
visible_objects: null        # objects the policy sees (the first N; the rest are zero slots); null: all
