"""The CLI and the operator import through one path (commands.import_steps, add_study):
the same files give the same grids, transforms, values and study settings either way."""
import numpy as np

from helpers import copy_series


def test_cli_and_operator_import_the_same_study(blender, empty_scene, tmp_path):
    from petct_fusion.addon import commands
    from petct_fusion.addon.scene import study
    from petct_fusion.addon.core import vdb
    bpy = blender
    folder = tmp_path / "ct"
    copy_series(str(folder))
    cli_blend = str(tmp_path / "cli" / "s.blend")
    commands.import_study(str(folder), None, cli_blend, log=lambda m: None)
    cli_obj = study.find_study(bpy.context.scene)
    cli_grids = vdb.read_vdb(bpy.path.abspath(cli_obj.data.filepath))
    cli_props = cli_obj.petct.to_params().to_dict()
    cli_matrix = np.array(cli_obj.matrix_world)
    scene = commands.clear_scene()
    assert bpy.ops.petct.import_study(directory=str(folder)) == {"FINISHED"}
    op_obj = study.find_study(scene)
    op_grids = vdb.read_vdb(bpy.path.abspath(op_obj.data.filepath))
    assert sorted(op_grids) == sorted(cli_grids) == ["ct"]
    for name, g in cli_grids.items():
        o = op_grids[name]
        assert o.shape == g.shape and o.units == g.units and o.modality == g.modality
        assert np.allclose(o.affine, g.affine) and np.array_equal(o.values, g.values)
        assert o.metadata == g.metadata
    assert op_obj.petct.to_params().to_dict() == cli_props
    assert np.allclose(np.array(op_obj.matrix_world), cli_matrix)
