"""Where one worker's time goes, from py-spy's raw samples (benchmarks/worker_profile.sh writes them):
the kernel, waiting (the generation barrier, round trips), the rest of the item's path, the start.

    python benchmarks/profile_split.py PROFILE.txt [...]
"""
import sys
from collections import Counter
def split(path):
    tot=0; c=Counter()
    for line in open(path):
        stack, n = line.rsplit(' ',1); n=int(n); tot+=n
        names=[f.split(' (')[0] for f in stack.split(';')]
        s=';'.join(names)
        if 'warm_kernel' in s: cat='start (kernel load)'
        elif 'score_population' in s or 'run_population' in s: cat='kernel'
        elif 'Condition.wait' in s or names[-1] in ('wait','recv'): cat='waiting (generation barrier, round trips)'
        else: cat='other (decode, offspring, encode, loop)'
        c[cat]+=n
    return tot,c
RATE_HZ = 200  # worker_profile.sh samples at this rate

for p in sys.argv[1:]:
    tot,c=split(p)
    print(p, f"{tot / RATE_HZ:.1f} s sampled:", ", ".join(f"{k} {v/tot*100:.1f} %" for k,v in c.most_common()))
