/* What every volume program samples the same way: the spike (SPEC 2), the lookup table
 * (SPEC 3) and a modality's value in its own index space (SPEC 1). */
float spike_alpha(float x, vec4 tf, vec2 amp)
{
  /* SPEC 2; zero widths are steps (the node groups divide by the same epsilon). */
  float d = x - tf.x;
  float left = clamp(d / max(tf.y, WIDTH_EPS) + 1.0, 0.0, 1.0);
  float right = clamp(1.0 - d / max(tf.z, WIDTH_EPS), 0.0, 1.0);
  float a = clamp(amp.x + (amp.y - amp.x) * min(left, right), 0.0, 1.0);
  return (x < tf.w) ? 0.0 : a;  /* empty space */
}

vec3 lut_colour(sampler2D lut, float x, vec2 window)
{
  float span = window.y - window.x;
  float u = (span != 0.0) ? clamp((x - window.x) / span, 0.0, 1.0) : float(x >= window.x);
  return texture(lut, vec2((u * (LUT_TEXELS - 1.0) + 0.5) / LUT_TEXELS, 0.5)).rgb;
}

float sample_value(sampler3D vol, mat4 index_from_world, vec4 size, vec4 decode, vec3 p,
                   out bool inside)
{
  vec3 idx = (index_from_world * vec4(p, 1.0)).xyz;
  /* SPEC 1: outside the voxel-centre box the modality contributes nothing. */
  inside = !(any(lessThan(idx, vec3(0.0))) || any(greaterThan(idx, size.xyz - 1.0)));
  return decode.x + decode.y * texture(vol, (idx + 0.5) / size.xyz).r;
}
