  vec3 c_{k};
#if defined(LH_REGIONS) && LH_REGIONS == {slot}
  float a_{k} = (P.{k}Size.w == 0.0) ? 0.0 : lh_regions(P.{k}IndexFromWorld, P.{k}Size, c_{k});
#else
  float a_{k} = modality({k}Volume, {k}Lut, PRE_TABLE({k}PreTable) P.{k}IndexFromWorld, P.{k}Size,
                         P.{k}Spike, P.{k}AmpWindow, P.{k}Decode, P.{k}Pre, back_pos, c_{k});
#endif
  float w_{k} = P.shares.{channel} * a_{k};
  alpha_f += w_{k};
  premult += w_{k} * c_{k};
