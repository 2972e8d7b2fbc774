import { api, ApiError, uploadWithProgress } from '../api.js';
import { h, sleep } from '../ui.js';
import { STATUS_WORDS } from '../words.js';

// Device id of an Xsens per-sensor export: "// DeviceId: 00B4227B" (MT Manager), "DeviceTag:,name" (DOT),
// else the last "_" token of the file name when it is 8 hex digits (docs/formats.md).
async function deviceId(file) {
  const head = await file.slice(0, 4096).text();
  let m = head.match(/^\/\/\s*DeviceId:\s*([0-9A-Fa-f]{8})/m) || head.match(/^DeviceTag:\s*,\s*([^\r\n,]+)/m);
  if (m) return m[1].trim().toUpperCase();
  m = file.name.replace(/\.[^.]+$/, '').match(/_([0-9A-Fa-f]{8})$/);
  return m ? m[1].toUpperCase() : null;
}

export async function render(view, [patientId], ctx) {
  const patient = await api('GET', `/api/patients/${patientId}`);
  if (!ctx.isCurrent()) return;
  let files = [];
  const input = h('input', { id: 'upload-files', type: 'file', multiple: true, accept: '.csv,.txt,.mtb' });
  const zone = h('div', { id: 'drop-zone', class: 'drop-zone' },
    h('p', {}, h('strong', {}, 'Drop the recording here'), ' — an open-CSV session, the two Xsens .txt exports (thigh and shank), or one .mtb log'),
    h('label', { for: 'upload-files', class: 'button secondary' }, 'Choose files…'), input);
  input.classList.add('sr-only');
  const list = h('ul', { id: 'upload-file-list' });
  const side = h('select', { id: 'upload-side' }, h('option', { value: 'right' }, 'Right knee'), h('option', { value: 'left' }, 'Left knee'));
  const task = h('select', { id: 'upload-task' }, ['lunge', 'squat', 'gait', 'other'].map((t) =>
    h('option', { value: t }, { lunge: 'Lunge', squat: 'Squat', gait: 'Walking', other: 'Other' }[t])));
  const pairing = h('div', { id: 'pairing', class: 'row', hidden: true });
  const submit = h('button', { id: 'upload-submit', type: 'submit', disabled: true }, 'Upload and analyse');
  const upBar = h('progress', { id: 'upload-progress', max: 100, value: 0 });
  const anBar = h('progress', { id: 'analysis-progress', max: 100, value: 0 });
  const stage = h('span', { id: 'analysis-stage', class: 'muted' }, '');
  const error = h('div', { id: 'upload-error', class: 'message error', role: 'alert', hidden: true });
  const progress = h('div', { id: 'upload-status', hidden: true },
    h('label', { for: 'upload-progress' }, 'Upload'), upBar, h('label', { for: 'analysis-progress' }, 'Analysis'), anBar, stage);
  const form = h('form', { id: 'upload-form', class: 'card' }, zone, list,
    h('div', { class: 'row' }, h('div', {}, h('label', { for: 'upload-side' }, 'Measured leg'), side),
      h('div', {}, h('label', { for: 'upload-task' }, 'Task'), task)),
    pairing, h('p', {}, submit), error, progress);

  async function setFiles(chosen) {
    files = [...chosen];
    error.hidden = true;
    list.replaceChildren(...files.map((f) => h('li', {}, `${f.name} (${(f.size / 1024).toFixed(0)} kB)`)));
    pairing.replaceChildren();
    pairing.hidden = true;
    if (files.length === 2) {
      const ids = await Promise.all(files.map(deviceId));
      const opts = () => files.map((f, i) => h('option', { value: String(i) }, ids[i] ? `${ids[i]} — ${f.name}` : f.name));
      const thigh = h('select', { id: 'thigh-file' }, opts());
      const shank = h('select', { id: 'shank-file' }, opts());
      shank.value = '1';
      const swap = (a, b) => a.addEventListener('change', () => { b.value = a.value === '0' ? '1' : '0'; });
      swap(thigh, shank); swap(shank, thigh);
      pairing.dataset.ids = JSON.stringify(ids);
      pairing.append(h('div', {}, h('label', { for: 'thigh-file' }, 'Thigh sensor'), thigh),
        h('div', {}, h('label', { for: 'shank-file' }, 'Shank sensor'), shank));
      if (ids.some((x) => !x)) pairing.append(h('p', { class: 'message warn' }, 'A device id could not be read from one file; the server will say which sensor is which if it can.'));
      pairing.hidden = false;
    }
    submit.disabled = files.length === 0;
  }
  input.addEventListener('change', () => setFiles(input.files));
  for (const ev of ['dragenter', 'dragover']) zone.addEventListener(ev, (e) => { e.preventDefault(); zone.classList.add('over'); });
  for (const ev of ['dragleave', 'drop']) zone.addEventListener(ev, (e) => { e.preventDefault(); zone.classList.remove('over'); });
  zone.addEventListener('drop', (e) => setFiles(e.dataTransfer.files));

  form.addEventListener('submit', async (e) => {
    e.preventDefault();
    if (!files.length) return;
    error.hidden = true;
    submit.disabled = true;
    progress.hidden = false;
    upBar.value = 0; anBar.value = 0; stage.textContent = '';
    const fd = new FormData();
    for (const f of files) fd.append('files', f, f.name);
    fd.append('side', side.value);
    fd.append('task', task.value);
    if (files.length === 2) {
      const ids = JSON.parse(pairing.dataset.ids || '[]');
      const t = ids[Number(document.getElementById('thigh-file').value)];
      const s = ids[Number(document.getElementById('shank-file').value)];
      if (t) fd.append('thigh_id', t);
      if (s) fd.append('shank_id', s);
    }
    try {
      const created = await uploadWithProgress(`/api/patients/${patient.id}/sessions`, fd, (f) => { upBar.value = 100 * f; });
      upBar.value = 100;
      for (;;) {
        const s = await api('GET', `/api/sessions/${created.id}`);
        anBar.value = s.progress_pct;
        stage.textContent = `${STATUS_WORDS[s.status]}${s.status === 'running' ? ': ' + s.analysis.stage : ''}`;
        if (s.status === 'done') { location.hash = `#/sessions/${created.id}`; return; }
        if (s.status === 'failed') throw new ApiError(422, s.analysis.error_message || 'the analysis failed');
        if (!ctx.isCurrent()) return;
        await sleep(300);
      }
    } catch (err) {
      error.textContent = err.status === 413 || err.status === 422 ? `The recording was not accepted: ${err.message}` : err.message;
      error.hidden = false;
      submit.disabled = false;
    }
  });
  view.append(h('p', { class: 'small' }, h('a', { href: `#/patients/${patient.id}` }, `← ${patient.display_name}`)),
    h('h1', {}, `Upload a recording for ${patient.display_name}`), form);
}
