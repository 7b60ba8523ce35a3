"""The study's viewport proxy: with the preview on, the viewport draws the study through the
preview only, in every shading mode.

A Geometry Nodes modifier, on in the viewport and off for renders, replaces the volume by
its bounding box there (displayed as bounds: an outline to see and click), so neither
Blender's smoke (Solid) nor EEVEE's render of the material (Material Preview, which
ignores a volume's display type) draws over or under the fused image. Final renders
(F12, the CLI, animations) evaluate the modifier off and see the volume itself.
"""

from .groups import PREFIX, versioned_group

PROXY_GROUP = PREFIX + "Viewport Proxy"
PROXY_MODIFIER = "PET/CT Preview"
PROXY_VERSION = 1


def ensure_proxy_group():
    ng, ready = versioned_group(PROXY_GROUP, "GeometryNodeTree", PROXY_VERSION)
    if ready:
        return ng
    ng.interface.new_socket(name="Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    ng.interface.new_socket(name="Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    gi = ng.nodes.new("NodeGroupInput")
    bounds = ng.nodes.new("GeometryNodeBoundBox")
    go = ng.nodes.new("NodeGroupOutput")
    gi.location, bounds.location, go.location = (-300, 0), (0, 0), (300, 0)
    ng.links.new(gi.outputs[0], bounds.inputs[0])
    ng.links.new(bounds.outputs[0], go.inputs[0])
    ng["petct_version"] = PROXY_VERSION
    return ng


def sync_viewport_proxy(obj, preview_on: bool):
    """The proxy modifier on (preview) or off (Blender's own display), never in renders."""
    mod = obj.modifiers.get(PROXY_MODIFIER)
    if mod is None:
        mod = obj.modifiers.new(PROXY_MODIFIER, "NODES")
    group = ensure_proxy_group()
    if mod.node_group is not group:
        mod.node_group = group
    if mod.show_render:
        mod.show_render = False
    if mod.show_viewport != preview_on:
        mod.show_viewport = preview_on
