#ifdef LH_REGIONS
/* transfer.region_alpha_colour over the classified modality's FL and FH textures (same
 * index space as its values): the largest opacity of the rectangles holding (FL, FH), and
 * their opacity-weighted mean colour. */
float lh_regions(mat4 index_from_world, vec4 size, out vec3 colour)
{
  colour = vec3(0.0);
  bool inside;
  vec4 as_is = vec4(0.0, 1.0, 0.0, 0.0);  /* full float: no decoding */
  float fl = sample_value(flVolume, index_from_world, size, as_is, worldPos, inside);
  float fh = sample_value(fhVolume, index_from_world, size, as_is, worldPos, inside);
  if (!inside) {
    return 0.0;
  }
  float a = 0.0, weight = 0.0;
  vec3 premult = vec3(0.0);
  for (int n = 0; n < MAX_LH_REGIONS; n++) {
    vec4 box = P.lhBox[n];
    if (fl >= box.x && fl <= box.y && fh >= box.z && fh <= box.w) {
      float w = clamp(P.lhColour[n].a, 0.0, 1.0);
      a = max(a, w);
      weight += w;
      premult += w * P.lhColour[n].rgb;
    }
  }
  colour = (weight > 0.0) ? premult / weight : vec3(0.0);
  return a;
}
#endif

/* Alpha and colour of one modality at worldPos, sampled in its own index space. With
 * pre-integration (pre.z > 0) they are the means over the segment to back_pos. */
float modality(sampler3D vol, sampler2D lut, PRE_TABLE_ARG mat4 index_from_world,
               vec4 size, vec4 tf, vec4 amp_window, vec4 decode, vec4 pre, vec3 back_pos,
               out vec3 colour)
{
  colour = vec3(0.0);
  if (size.w == 0.0) {
    return 0.0;
  }
  bool inside;
  float x = sample_value(vol, index_from_world, size, decode, worldPos, inside);
  if (!inside) {
    return 0.0;
  }
#ifdef PREINTEGRATE
  bool back_inside;
  float xb = sample_value(vol, index_from_world, size, decode, back_pos, back_inside);
  xb = back_inside ? xb : x;
  vec2 uv = (clamp((vec2(x, xb) - pre.x) / (pre.y - pre.x), 0.0, 1.0) * (PRE_TEXELS - 1.0) + 0.5) /
            PRE_TEXELS;
  vec4 m = texture(pre_table, uv);  /* (mean alpha * colour, mean alpha) */
  colour = (m.a > 0.0) ? m.rgb / m.a : vec3(0.0);
  return clamp(m.a, 0.0, 1.0);
#else
  float a = spike_alpha(x, tf, amp_window.xy);
  if (a > 0.0) {  /* most fragments are empty space: no table fetch for them */
    colour = lut_colour(lut, x, amp_window.zw);
  }
  return a;
#endif
}

void main()
{
  /* The cutaway (core/clipping.py), in the study's object space: inside the kept box and
   * behind the plane (edges kept). Without a clip the box is unbounded and the plane zero. */
  vec3 objPos = (P.objectFromWorld * vec4(worldPos, 1.0)).xyz;
  if (any(lessThan(objPos, P.clipLo.xyz)) || any(greaterThan(objPos, P.clipHi.xyz)) ||
      dot(P.clipPlane.xyz, objPos) > P.clipPlane.w) {
    discard;
  }
  bool ortho = P.camPos.w > 0.5;
  vec3 ray = ortho ? P.viewDir.xyz : normalize(worldPos - P.camPos.xyz);
  /* This fragment's step along its own ray: the plane spacing over the cosine to the
   * view axis (1 in orthographic views). */
  float step_m = P.viewDir.w / (ortho ? 1.0 : max(dot(ray, P.viewDir.xyz), 1e-3));
  vec3 back_pos = worldPos + ray * step_m;
  /* SPEC 5 over the study's images (transfer.fuse_shares): share x alpha each. */
  float alpha_f = 0.0;
  vec3 premult = vec3(0.0);
FUSE_MODALITIES
  if (alpha_f <= 0.0) {
    discard;
  }
  vec3 colour = premult / alpha_f;
  /* SPEC 4: extinction per metre, then the opacity of the fragment's step. */
  float sigma = -log(1.0 - min(alpha_f, ALPHA_CLAMP)) / P.fusion.y;
  float alpha_d = 1.0 - exp(-sigma * step_m);
  fragColor = vec4(colour * alpha_d, alpha_d);
}
