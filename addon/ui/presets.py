"""TF presets through Blender's preset system, one menu per modality.

Shipped presets are core/presets.py's (CT bone, soft tissue, lung, fat, vessels; PET uptake,
hot spots, overview): listed first and applied by petct.apply_preset; they are not files,
so they cannot be overwritten or removed. User presets are Blender preset files (Python)
saved by the add-preset operators into the user's scripts folder under
presets/petct_fusion/<modality>/, listed below the shipped ones and removable.
"""
import bpy
from bl_operators.presets import AddPresetBase
from bpy.props import StringProperty

from ..core import presets
from ..scene.study import is_study

MODALITY_VALUES = ("centre", "left_width", "right_width", "alpha_min", "alpha_max", "lut", "window_lo",
                   "window_hi")


def _title(name: str) -> str:
    return name.split("_", 1)[1].replace("_", " ").title()


class PETCT_OT_apply_preset(bpy.types.Operator):
    """Apply a shipped TF preset to the active study"""
    bl_idname = "petct.apply_preset"
    bl_label = "Apply Preset"
    bl_options = {"REGISTER", "UNDO"}

    name: StringProperty(name="Preset")

    @classmethod
    def poll(cls, context):
        return is_study(context.active_object)

    def execute(self, context):
        try:
            modality, style = presets.preset(self.name)
        except KeyError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        getattr(context.active_object.petct, modality).set_style(style)
        context.active_object.update_tag()
        getattr(bpy.types, f"PETCT_MT_{modality}_presets").bl_label = _title(self.name)
        return {"FINISHED"}


def _menu(modality: str, shipped: dict):
    class Menu(bpy.types.Menu):
        bl_label = f"{modality.upper()} Presets"
        bl_idname = f"PETCT_MT_{modality}_presets"
        preset_subdir = f"petct_fusion/{modality}"
        preset_operator = "script.execute_preset"

        def draw(self, context):
            layout = self.layout
            for name in shipped:
                layout.operator("petct.apply_preset", text=_title(name)).name = name
            layout.separator()
            bpy.types.Menu.draw_preset(self, context)   # the user's presets
    Menu.__name__ = f"PETCT_MT_{modality}_presets"
    return Menu


def _add_operator(modality: str):
    class AddPreset(AddPresetBase, bpy.types.Operator):
        bl_idname = f"petct.{modality}_preset_add"
        bl_label = f"Add {modality.upper()} Preset"
        bl_description = f"Save the {modality.upper()} TF, lookup table and window as a user preset (or remove one)"
        preset_menu = f"PETCT_MT_{modality}_presets"
        preset_subdir = f"petct_fusion/{modality}"
        preset_defines = [f"m = bpy.context.active_object.petct.{modality}"]
        preset_values = [f"m.{v}" for v in MODALITY_VALUES]

        def execute(self, context):
            if self.remove_active:   # Blender finds the active preset by a display name that
                # differs in case from the one it shows for a name of several words ("Ui Test"
                # against "Ui test"), so it never removes those: find the file ourselves.
                stem = _active_preset_file(self.preset_menu, self.preset_subdir)
                if stem is None:
                    self.report({"WARNING"}, "no user preset is active")
                    return {"CANCELLED"}
                self.remove_active, self.remove_name, self.name = False, True, stem
            return AddPresetBase.execute(self, context)
    AddPreset.__name__ = f"PETCT_OT_{modality}_preset_add"
    return AddPreset


def _active_preset_file(menu_name: str, subdir: str):
    """The file stem of the menu's active user preset (its label), matched case-blind."""
    import os
    label = getattr(bpy.types, menu_name).bl_label
    for folder in bpy.utils.preset_paths(subdir):
        for f in sorted(os.listdir(folder)):
            stem, ext = os.path.splitext(f)
            if ext == ".py" and bpy.path.display_name(stem).lower() == label.lower():
                return stem
    return None


PRESET_CLASSES = (PETCT_OT_apply_preset, *(_menu(key, shipped) for key, shipped in presets.SHIPPED.items()),
                  *(_add_operator(key) for key in presets.SHIPPED))


def draw_preset_row(layout, modality: str):
    """The preset menu (labelled with the preset last applied or saved, as Blender's own
    preset menus are) and its add and remove buttons."""
    row = layout.row(align=True)
    menu = getattr(bpy.types, f"PETCT_MT_{modality}_presets")
    default = f"{modality.upper()} Presets"
    row.menu(menu.__name__, text=default if menu.bl_label in ("Presets", default) else menu.bl_label)
    row.operator(f"petct.{modality}_preset_add", text="", icon="ADD")
    row.operator(f"petct.{modality}_preset_add", text="", icon="REMOVE").remove_active = True
