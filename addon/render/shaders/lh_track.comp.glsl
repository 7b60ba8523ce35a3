/* Textures hold the numpy [i][j][k] arrays as they lie in memory (k fastest): texel (k, j, i). */
vec4 fetch(ivec3 c) { return texelFetch(field, c.zyx, 0); }

/* Positions are in the volume's voxels (slices counted from the volume's first, not the
   window's), so float32 round-off does not depend on where a slab's window begins; p - origin
   is exact (integer slices, |p| < 2^24). */
vec3 inWindow(vec3 p) { return p - vec3(0.0, 0.0, float(origin)); }

/* lh.trilinear_packed: clamp to the field, the upper corner index at most shape - 2. */
vec4 trilinear(vec3 p) {
  vec3 q = clamp(inWindow(p), vec3(0.0), vec3(shape - 1));
  ivec3 i0 = min(ivec3(floor(q)), max(shape - 2, ivec3(0)));
  vec3 f = q - vec3(i0);
  ivec3 i1 = min(i0 + 1, shape - 1);
  vec4 c00 = mix(fetch(ivec3(i0.x, i0.y, i0.z)), fetch(ivec3(i0.x, i0.y, i1.z)), f.z);
  vec4 c01 = mix(fetch(ivec3(i0.x, i1.y, i0.z)), fetch(ivec3(i0.x, i1.y, i1.z)), f.z);
  vec4 c10 = mix(fetch(ivec3(i1.x, i0.y, i0.z)), fetch(ivec3(i1.x, i0.y, i1.z)), f.z);
  vec4 c11 = mix(fetch(ivec3(i1.x, i1.y, i0.z)), fetch(ivec3(i1.x, i1.y, i1.z)), f.z);
  return mix(mix(c00, c01, f.y), mix(c10, c11, f.y), f.x);
}

vec3 velocity(vec4 s, float dir, out float mag) {
  mag = length(s.xyz);
  vec3 unit = mag > 0.0 ? s.xyz / mag : vec3(0.0);
  return dir * unit / spacing;       /* index units per mm of path */
}

float track(vec3 seed, float dir) {
  vec3 pos = seed;
  vec4 here = trilinear(pos);
  float value = here.w;
  float last_mag = -1.0;             /* no previous step yet */
  bool falling = false;              /* |g| has started to fall along the track */
  for (int step = 0; step < maxSteps; step++) {
    float mag, mag2;
    vec3 k1 = velocity(here, dir, mag);
    if (mag < epsilon) break;
    vec3 k2 = velocity(trilinear(pos + stepMm * k1), dir, mag2);
    vec3 p_new = pos + 0.5 * stepMm * (k1 + k2);
    vec3 w = inWindow(p_new);
    if (any(lessThan(w, vec3(0.0))) || any(greaterThan(w, vec3(shape - 1)))) break;
    vec4 there = trilinear(p_new);
    if (dir * (there.w - value) <= 0.0) break;     /* monotonic, or the track ends */
    if (falling && mag > last_mag) break;          /* past the plateau between two boundaries */
    if (last_mag >= 0.0 && mag < last_mag) falling = true;
    last_mag = mag;
    pos = p_new;
    value = there.w;
    here = there;
  }
  return value;
}

void main() {
  /* One invocation per boundary voxel (the slab's seeds, compacted): no work for the inner
     voxels, which keep their value. Invocations run in rows of rowInvocations. */
  int n = int(gl_GlobalInvocationID.y) * rowInvocations + int(gl_GlobalInvocationID.x);
  if (n >= seedCount) return;
  ivec2 texel = ivec2(n % texelRow, n / texelRow);
  vec2 seed = texelFetch(seeds, texel, 0).rg;   /* (i * ny + j, k): exact integers in float */
  int row = int(seed.x);
  ivec3 src = ivec3(row / shape.y, row % shape.y, int(seed.y) + coreOffset + origin);
  float low = track(vec3(src), -1.0);
  float high = track(vec3(src), 1.0);
  imageStore(flfh, texel, vec4(min(low, high), max(low, high), 0.0, 0.0));
}
