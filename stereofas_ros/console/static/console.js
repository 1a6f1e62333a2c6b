// stereofas console: the views and state over one WebSocket, the actions as JSON POSTs.
'use strict';
const VIEWS = ['rgb', 'ir', 'depth', 'overlay'];
const token = new URLSearchParams(location.search).get('token');
const q = (path) => token ? `${path}${path.includes('?') ? '&' : '?'}token=${encodeURIComponent(token)}` : path;
const $ = (sel) => document.querySelector(sel);
const form = $('#session');
let sock = null;
let lastSessions = '';

function formValues() {
  const out = {};
  for (const el of form.querySelectorAll('input[name], select[name], textarea[name]')) {
    if (el.name !== 'duration_s') out[el.name] = el.value;
  }
  return out;
}

function showErrors(errors) {
  for (const span of form.querySelectorAll('.err[data-for]')) {
    span.textContent = (errors || {})[span.dataset.for] || '';
  }
}

async function post(path, body) {
  const r = await fetch(q(path), {method: 'POST', headers: {'Content-Type': 'application/json'},
                                  body: JSON.stringify(body || {})});
  return [r.status, await r.json()];
}

async function start(step) {
  const d = $('#duration').value.trim();
  const [code, body] = await post('/api/start', {form: formValues(), step: step,
                                                 duration_s: d ? Number(d) : null});
  showErrors(body.errors);
  $('#message').textContent = code === 200 ? '' : body.error;
}

function showResult(last) {
  $('#result').hidden = !last;
  if (!last) return;
  $('#resulttext').textContent = `${last.name}: ${last.messages ?? '?'} messages, ${last.dropped ?? '?'} dropped` +
    (last.error ? ` (${last.error})` : '');
  $('#resulttopics').innerHTML = '';
  for (const [t, v] of Object.entries(last.topics || {})) {
    const tr = $('#resulttopics').insertRow();
    tr.insertCell().textContent = t; tr.insertCell().textContent = v.count;
    tr.insertCell().textContent = `${v.dropped} dropped`;
  }
  const src = q(last.preview);
  if ($('#resultpreview').dataset.src !== src) {
    $('#resultpreview').dataset.src = src; $('#resultpreview').src = src;
  }
}

function showProtocol(p) {
  $('#protocol').hidden = !p;
  if (!p) return;
  $('#protoname').textContent = p.name;
  const ol = $('#steps');
  ol.innerHTML = '';
  let current = false;
  p.steps.forEach((s, i) => {
    const li = document.createElement('li');
    li.textContent = `${s.label ? s.label + ': ' : ''}${s.attack_type}${s.pai_id ? ' ' + s.pai_id : ''}, ${s.lighting || '-'},` +
      ` ${s.distance_m} m, ${s.duration_s ? s.duration_s + ' s' : 'manual'} `;
    if (s.done) li.classList.add('done');
    else if (!current) { li.classList.add('current'); current = true; }
    const b = document.createElement('button');
    b.type = 'button'; b.textContent = 'record this step'; b.dataset.step = i;
    b.onclick = () => start(i);
    li.appendChild(b);
    ol.appendChild(li);
  });
}

function showStatus(rows) {
  const tb = $('#status tbody');
  tb.innerHTML = '';
  for (const r of rows) {
    const tr = tb.insertRow();
    tr.className = r.level;
    for (const c of [r.name, r.level, `${r.rate_hz || '-'}/${r.expected_hz || '-'}`, r.dropped || '-',
                     `${r.latency_p50_ms || '-'}/${r.latency_p95_ms || '-'}`, r.cpu_percent || '-', r.message]) {
      tr.insertCell().textContent = c;
    }
  }
}

function showState(s) {
  $('#recorder').textContent = `recorder: ${s.recorder || 'none found'}`;
  const rec = s.recording;
  $('#recbadge').textContent = rec ? `recording ${rec.name}` : 'idle';
  $('#recbadge').className = 'badge ' + (rec ? 'rec' : 'idle');
  $('#countdown').textContent = rec ? (rec.remaining_s !== null ? `${Math.ceil(rec.remaining_s)} s left`
                                                              : `${Math.floor(rec.elapsed_s)} s`) : '';
  $('#start').disabled = !!rec || !s.recorder;
  $('#stop').disabled = !rec;
  for (const b of document.querySelectorAll('#steps button')) b.disabled = !!rec || !s.recorder;
  showResult(s.last);
  showProtocol(s.protocol);
  showStatus(s.status || []);
  const h = s.hints;
  $('#hintline').textContent = h ? `face: ${h.face === null ? '?' : (h.face ? 'in view' : 'not found')}` +
    `, distance: ${h.distance_m === null ? '?' : h.distance_m.toFixed(2) + ' m'}` +
    `, exposure: ${h.exposure || '?'}${h.sharpness !== null ? ', sharpness ' + h.sharpness.toFixed(0) : ''}` : '';
  $('#hints').innerHTML = '';
  for (const m of (s.hints && s.hints.messages) || []) {
    const li = document.createElement('li'); li.textContent = m; $('#hints').appendChild(li);
  }
  const key = JSON.stringify([s.last && s.last.name, rec && rec.name]);
  if (key !== lastSessions) { lastSessions = key; loadSessions(); }
}

async function loadSessions() {
  const r = await fetch(q('/api/sessions'));
  const body = await r.json();
  const tb = $('#sessions tbody');
  tb.innerHTML = '';
  for (const s of body.sessions) {
    const m = s.metadata, tr = tb.insertRow();
    for (const c of [s.name, m.subject_id, m.attack_type, m.pai_id, m.lighting, m.distance_m, m.operator,
                     s.messages, s.dropped]) tr.insertCell().textContent = c;
    const b = document.createElement('button');
    b.type = 'button'; b.textContent = 'preview';
    b.onclick = () => { const img = $('#sessionpreview'); img.hidden = false;
                        img.src = q(`/api/sessions/${encodeURIComponent(s.name)}/preview.png`); };
    tr.insertCell().appendChild(b);
  }
}

function connect() {
  const url = `${location.protocol === 'https:' ? 'wss' : 'ws'}://${location.host}${q('/ws')}`;
  sock = new WebSocket(url);
  sock.binaryType = 'blob';
  sock.onopen = () => sock.send(JSON.stringify({subject_id: form.subject_id.value}));
  sock.onmessage = (ev) => {
    if (typeof ev.data === 'string') { showState(JSON.parse(ev.data)); return; }
    ev.data.slice(0, 1).arrayBuffer().then((head) => {
      const img = $(`#view-${VIEWS[new Uint8Array(head)[0]]}`);
      const old = img.src;
      img.onload = () => { if (sock.readyState === 1) sock.send('{"ack": 1}'); };
      img.src = URL.createObjectURL(ev.data.slice(1, ev.data.size, 'image/jpeg'));
      img.dataset.frames = Number(img.dataset.frames) + 1;
      if (old.startsWith('blob:')) URL.revokeObjectURL(old);
    });
  };
  sock.onclose = () => setTimeout(connect, 1000);
}

async function init() {
  const schema = await (await fetch(q('/api/form'))).json();
  for (const a of schema.attack_types) form.attack_type.add(new Option(a, a));
  let timer = null;
  form.addEventListener('input', () => {
    clearTimeout(timer);
    timer = setTimeout(async () => {
      const [, body] = await post('/api/validate', {form: formValues()});
      showErrors(body.errors);
      if (sock && sock.readyState === 1) sock.send(JSON.stringify({subject_id: form.subject_id.value}));
    }, 250);
  });
  $('#start').onclick = () => start(null);
  $('#stop').onclick = async () => {
    const [code, body] = await post('/api/stop');
    $('#message').textContent = code === 200 ? '' : body.error;
  };
  connect();
}
init();
