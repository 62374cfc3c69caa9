import sys, statistics as st, collections
rows=[l.split() for l in open(sys.argv[1]) if l.strip()]
A,Bn=sys.argv[2],sys.argv[3]
d=collections.defaultdict(dict)
for B,r,x,t in rows: d[(int(B),int(r))][x]=float(t)
for B in sorted({k[0] for k in d}):
    pairs=[(v[A],v[Bn]) for k,v in d.items() if k[0]==B and A in v and Bn in v]
    ratios=sorted(b/a for a,b in pairs)
    print(f"B={B}: {A} median {st.median(p[0] for p in pairs):.2f} ms, {Bn} median {st.median(p[1] for p in pairs):.2f} ms, {Bn}/{A} paired median {st.median(ratios):.3f} (range {ratios[0]:.2f}-{ratios[-1]:.2f}, {sum(r<1 for r in ratios)}/{len(ratios)} faster)")
