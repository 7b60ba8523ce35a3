  if (count.{channel} > 0.0) {{
    float v_{k} = (PROJECTION == PROJECTION_MEAN) ? acc.{channel} / count.{channel} : acc.{channel};
    colour += P.shares.{channel} * lut_colour({k}Lut, v_{k}, P.{k}AmpWindow.zw);
    covered += P.shares.{channel};
  }}
