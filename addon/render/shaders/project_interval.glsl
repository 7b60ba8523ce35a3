  if (P.shares.{channel} > 0.0 && P.{k}Size.w != 0.0) {{
    vec2 r_{k} = box_interval(P.{k}IndexFromWorld, vec3(0.0), P.{k}Size.xyz - 1.0, origin, dir);
    if (r_{k}.x > r_{k}.y) {{  /* missed by round-off along a face? the face's tolerance decides */
      r_{k} = box_interval(P.{k}IndexFromWorld, vec3(-ON_EDGE_VOXELS), P.{k}Size.xyz - 1.0 + ON_EDGE_VOXELS,
                           origin, dir);
    }}
    if (r_{k}.x <= r_{k}.y) {{
      t0 = min(t0, r_{k}.x);
      t1 = max(t1, r_{k}.y);
    }}
  }}
