/* A projection of the numeric contract (section 6a) in one pass: each fragment marches its
 * own ray at the reference's sample positions (t0 + k * step from where the ray enters the
 * first sampled grid, both ends included), takes each modality's max, min or mean, and
 * writes the share-weighted LUT colours, premultiplied by the shares the ray sampled. */

#define PROJECTION_MIP 1
#define PROJECTION_MINIP 2
#define PROJECTION_MEAN 3
#if PROJECTION == PROJECTION_MIP
#define REDUCE(a, x) max(a, x)
#define START -3.0e38
#elif PROJECTION == PROJECTION_MINIP
#define REDUCE(a, x) min(a, x)
#define START 3.0e38
#else
#define REDUCE(a, x) ((a) + (x))
#define START 0.0
#endif

/* [t_enter, t_exit] of the ray origin + t * dir in the box [lo, hi] of the space `m` maps to
 * (empty: enter > exit). */
vec2 box_interval(mat4 m, vec3 lo, vec3 hi, vec3 origin, vec3 dir)
{
  vec3 o = (m * vec4(origin, 1.0)).xyz;
  vec3 d = (m * vec4(dir, 0.0)).xyz;
  float enter = -3.0e38, leave = 3.0e38;
  for (int a = 0; a < 3; a++) {
    if (abs(d[a]) < 1e-30) {
      if (o[a] < lo[a] || o[a] > hi[a]) {
        return vec2(1.0, -1.0);
      }
      continue;
    }
    float ta = (lo[a] - o[a]) / d[a], tb = (hi[a] - o[a]) / d[a];
    enter = max(enter, min(ta, tb));
    leave = min(leave, max(ta, tb));
  }
  return vec2(enter, leave);
}

/* A modality's value at p, and whether p lies in its extent (within ON_EDGE_VOXELS: float
 * round-off must not drop a sample on the first or last voxel centre). */
float project_sample(sampler3D vol, mat4 index_from_world, vec4 size, vec4 decode, vec3 p, out bool inside)
{
  vec3 idx = (index_from_world * vec4(p, 1.0)).xyz;
  inside = !(any(lessThan(idx, vec3(-ON_EDGE_VOXELS))) || any(greaterThan(idx, size.xyz - 1.0 + ON_EDGE_VOXELS)));
  return decode.x + decode.y * texture(vol, (idx + 0.5) / size.xyz).r;
}

void main()
{
  vec4 near_h = WorldFromClip * vec4(ndc, -1.0, 1.0);
  vec4 far_h = WorldFromClip * vec4(ndc, 1.0, 1.0);
  vec3 origin = near_h.xyz / near_h.w;
  vec3 ray = far_h.xyz / far_h.w - origin;
  float depth = length(ray);
  vec3 dir = ray / depth;
  float t0 = 3.0e38, t1 = -3.0e38;
PROJECT_INTERVALS
  t0 = max(t0, 0.0);
  t1 = min(t1, depth);
  /* The cutaway (core/clipping.py): its box and plane in the study's object space. */
  vec2 kept = box_interval(P.objectFromWorld, P.clipLo.xyz, P.clipHi.xyz, origin, dir);
  t0 = max(t0, kept.x);
  t1 = min(t1, kept.y);
  vec3 o_obj = (P.objectFromWorld * vec4(origin, 1.0)).xyz;
  vec3 d_obj = (P.objectFromWorld * vec4(dir, 0.0)).xyz;
  float along = dot(P.clipPlane.xyz, d_obj), at = P.clipPlane.w - dot(P.clipPlane.xyz, o_obj);
  if (abs(along) > 1e-30) {
    if (along > 0.0) {
      t1 = min(t1, at / along);
    }
    else {
      t0 = max(t0, at / along);
    }
  }
  else if (at < 0.0) {
    discard;
  }
  if (!(t1 >= t0)) {
    discard;
  }
  float step_m = P.viewDir.w;
  int n = min(int(floor((t1 - t0) / step_m + ON_EXIT_STEPS)) + 1, MAX_SAMPLES);
  vec4 acc = vec4(START), count = vec4(0.0);
  for (int k = 0; k < n; k++) {
    vec3 p = origin + (t0 + float(k) * step_m) * dir;
PROJECT_SAMPLES
  }
  vec3 colour = vec3(0.0);
  float covered = 0.0;
PROJECT_COLOURS
  if (covered <= 0.0) {
    discard;
  }
  fragColor = vec4(colour, covered);
}
