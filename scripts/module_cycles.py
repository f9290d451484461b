#!/usr/bin/env python3
"""Import circles between the top-level modules of each crate (`use crate::X` outside
comments and test modules). Run from the repository root: `python3 scripts/module_cycles.py`;
exits 1 when a crate has one."""
import collections
import os
import re
import sys

found = False
def modname(root,path):
    rel=os.path.relpath(path,root)[:-3]
    parts=rel.split('/')
    if parts[-1] in('mod','lib','main'): parts=parts[:-1]
    return parts[0] if parts else ''
for crate,root in [('field','field/src'),('dem','dem/src'),('rom','rom/src'),('pbm','pbm/src'),('derom','src')]:
    g=collections.defaultdict(set); why={}
    for dp,_,fs in os.walk(root):
        for f in fs:
            if not f.endswith('.rs'): continue
            p=os.path.join(dp,f)
            if '/tests' in p or f=='tests.rs': continue
            m=modname(root,p)
            if not m: continue
            txt=open(p).read().split('#[cfg(test)]')[0]
            for line in txt.split('\n'):
                if line.strip().startswith('//'): continue
                for t in re.findall(r'crate::([a-z_]+)',line):
                    if t!=m: g[m].add(t); why[(m,t)]=line.strip()[:90]
    cyc=set()
    def dfs(u,stack):
        for v in g[u]:
            if v in stack:
                c=stack[stack.index(v):]
                i=c.index(min(c)); cyc.add(tuple(c[i:]+c[:i])); continue
            if len(stack)<8: dfs(v,stack+[v])
    for u in list(g): dfs(u,[u])
    found = found or bool(cyc)
    print(crate,'cycles:',sorted(cyc))
    for c in sorted(cyc)[:5]:
        for a,b in zip(c,c[1:]+c[:1]): print('   ',a,'->',b,':',why[(a,b)])
sys.exit(1 if found else 0)
