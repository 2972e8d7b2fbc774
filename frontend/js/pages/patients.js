import { api } from '../api.js';
import { fmtDate, h } from '../ui.js';

export async function render(view, _params, ctx) {
  const search = h('input', { id: 'patient-search', type: 'search', placeholder: 'Name, record number or pseudonym',
    'aria-label': 'Search patients' });
  const tbody = h('tbody');
  const table = h('table', { id: 'patient-table' },
    h('thead', {}, h('tr', {}, h('th', { scope: 'col' }, 'Patient'), h('th', { scope: 'col' }, 'Record no.'),
      h('th', { scope: 'col' }, 'Pseudonym'), h('th', { scope: 'col', class: 'num' }, 'Sessions'),
      h('th', { scope: 'col' }, 'Last session'))), tbody);
  const empty = h('p', { class: 'muted', hidden: true }, 'No patient matches.');

  const name = h('input', { id: 'new-patient-name', type: 'text', required: true, maxlength: 200 });
  const ext = h('input', { id: 'new-patient-external-id', type: 'text', maxlength: 100 });
  const dob = h('input', { id: 'new-patient-dob', type: 'date' });
  const formError = h('div', { class: 'message error', role: 'alert', hidden: true });
  const form = h('form', { id: 'new-patient-form', class: 'card' }, h('h2', {}, 'New patient'),
    h('div', { class: 'row' },
      h('div', {}, h('label', { for: 'new-patient-name' }, 'Name'), name),
      h('div', {}, h('label', { for: 'new-patient-external-id' }, 'Record number (optional)'), ext),
      h('div', {}, h('label', { for: 'new-patient-dob' }, 'Date of birth (optional)'), dob),
      h('div', { class: 'auto' }, h('button', { id: 'new-patient-submit', type: 'submit' }, 'Add patient'))),
    formError);

  async function load() {
    const q = search.value.trim();
    const list = await api('GET', '/api/patients' + (q ? `?q=${encodeURIComponent(q)}` : ''));
    if (!ctx.isCurrent()) return;
    tbody.replaceChildren(...list.map((p) => {
      const link = h('a', { href: `#/patients/${p.id}` }, p.display_name);
      const tr = h('tr', { class: 'clickable', dataset: { patientId: p.id } },
        h('td', {}, link), h('td', {}, p.external_id || '–'), h('td', {}, p.pseudonym),
        h('td', { class: 'num' }, p.session_count), h('td', {}, fmtDate(p.last_session_at)));
      tr.addEventListener('click', (e) => { if (e.target.tagName !== 'A') location.hash = `#/patients/${p.id}`; });
      return tr;
    }));
    empty.hidden = list.length > 0;
  }
  let timer;
  search.addEventListener('input', () => { clearTimeout(timer); timer = setTimeout(() => load().catch(report), 200); });
  const report = (err) => { formError.textContent = err.message; formError.hidden = false; };
  form.addEventListener('submit', async (e) => {
    e.preventDefault();
    formError.hidden = true;
    if (!name.value.trim()) { report({ message: 'Enter a name (or any label) for the patient.' }); return; }
    try {
      const p = await api('POST', '/api/patients', { display_name: name.value.trim(),
        external_id: ext.value.trim() || null, date_of_birth: dob.value || null });
      location.hash = `#/patients/${p.id}`;
    } catch (err) { report(err); }
  });
  view.append(h('h1', {}, 'Patients'), h('div', { class: 'card' }, search, h('div', { style: 'margin-top:10px' }, table), empty), form);
  await load();
}
