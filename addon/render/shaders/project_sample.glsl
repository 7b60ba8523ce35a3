    if (P.shares.{channel} > 0.0 && P.{k}Size.w != 0.0) {{
      bool in_{k};
      float x_{k} = project_sample({k}Volume, P.{k}IndexFromWorld, P.{k}Size, P.{k}Decode, p, in_{k});
      if (in_{k}) {{
        acc.{channel} = REDUCE(acc.{channel}, x_{k});
        count.{channel} += 1.0;
      }}
    }}
